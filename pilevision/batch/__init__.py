"""Stage 5: many frames (video files, image folders) in parallel, resumable."""

from .profile_store import complete_frames, read_profiles
from .run import (
    EXECUTORS,
    PROFILE_POINTS,
    BatchSummary,
    decimate_profile,
    process_frame,
    process_video_chunk,
    read_frames_table,
    run_batch,
)

__all__ = [
    "BatchSummary",
    "run_batch",
    "process_frame",
    "process_video_chunk",
    "decimate_profile",
    "read_frames_table",
    "read_profiles",
    "complete_frames",
    "EXECUTORS",
    "PROFILE_POINTS",
]
