"""CAN log readers and writers, one module per format behind a registry chosen by file suffix (docs/contract.md §2).

Readers return frames in bulk as numpy arrays (:class:`FrameArrays`), never one Python object per frame.
"""

from fmtvproc.canlog.frames import FrameArrays

__all__ = ["FrameArrays"]
