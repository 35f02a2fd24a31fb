"""The decode stage: raw recordings (CAN logs, LapDAQ channels, weather) into the decoded tables of
docs/contract.md §4."""
