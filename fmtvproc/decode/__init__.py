"""The decode stage: raw recordings (CAN logs, LapDAQ channels, weather) into the decoded tables of DESIGN.md §4."""
