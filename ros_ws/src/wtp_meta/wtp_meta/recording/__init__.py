"""Episode recording: one rosbag2 MCAP bag per episode (``bag``), the ``wtp_msgs`` types it is written with
(``interfaces``), and recording the gym bridge (``offline``)."""

from wtp_meta.recording.bag import EpisodeBag, episode_bag_path, find_bags, find_partial_bags, is_partial
from wtp_meta.recording.interfaces import (
    RecordingError,
    interface_files,
    message_definition,
    rosbags_message,
    typestore,
)
from wtp_meta.recording.offline import EpisodeRecorder, record_episodes

__all__ = [
    "EpisodeBag",
    "EpisodeRecorder",
    "RecordingError",
    "episode_bag_path",
    "find_bags",
    "find_partial_bags",
    "interface_files",
    "is_partial",
    "message_definition",
    "record_episodes",
    "rosbags_message",
    "typestore",
]
