"""Stage 5: many frames (video files, image folders) in parallel, resumable."""

from .._lazy import attributes

__all__ = [
    "BatchSummary",
    "run_batch",
    "process_frame",
    "process_video_chunk",
    "decimate_profile",
    "read_frames_table",
    "EXECUTORS",
    "PROFILE_POINTS",
    "complete_frames",
    "read_profiles",
]

#: where each public name lives (imported on first use)
_NAMES = {
    "EXECUTORS": ".run",
    "PROFILE_POINTS": ".run",
    "BatchSummary": ".run",
    "decimate_profile": ".run",
    "process_frame": ".run",
    "process_video_chunk": ".run",
    "read_frames_table": ".run",
    "run_batch": ".run",
    "complete_frames": ".profile_store",
    "read_profiles": ".profile_store",
}
__getattr__, __dir__ = attributes(__name__, _NAMES)
