"""Episodes in MCAP files, laid out as rosbag2's MCAP plugin writes them, and read back.

Writing: :class:`EpisodeWriter` (``writer``) writes one MCAP file; :class:`EpisodeRecorder`
(``recording``) routes the raw CDR messages of one simulator, as the recorder node receives
them, into one such file per episode. The messages are encoded by ``cdr`` from the message
definitions that ``definitions`` reads from the installed ``.msg`` files.

Reading: ``reader`` reads a file's records, raising :class:`McapError` (file and byte offset)
for a truncated or corrupt file or, salvaging, keeping the complete chunks before the break;
:func:`iter_episodes` / :func:`read_episodes` (``assembly``) turn them into :class:`Episode`
objects, and :func:`fill_replay` (``fill``) turns those into ``MultiViewReplay`` transitions.

Everything here is ROS-free: topic names and types come from ``vibr_interface``, CDR
(de)serialization from ``mcap_ros2``. The file layout is in docs/data.md.

Enters: a simulator's raw messages (``nodes.recorder``) or MCAP files. Leaves: MCAP files, and
``Episode`` objects joined by ``observations.sync``. Next: ``training`` fills its replay from
them. Imports ``observations``.
"""

from .assembly import Episode, iter_episodes, read_episodes
from .fill import fill_replay
from .reader import McapError
from .recording import IMAGE_CODECS, EpisodeRecorder, RecorderStats
from .writer import EpisodeWriter, episode_metadata

__all__ = ["IMAGE_CODECS", "Episode", "EpisodeRecorder", "EpisodeWriter", "McapError", "RecorderStats",
           "episode_metadata", "fill_replay", "iter_episodes", "read_episodes"]
