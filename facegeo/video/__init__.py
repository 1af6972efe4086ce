"""Video: frame I/O, landmark tracks through a clip, and sequence alignment (thesis chapter 4)."""

from .io import (VideoInfo, VideoWriter, content_hash, iter_frames, probe_video, read_frames, read_video_frames,
                 write_video)

__all__ = ["VideoInfo", "VideoWriter", "content_hash", "iter_frames", "probe_video", "read_frames",
           "read_video_frames", "write_video"]
