"""Episode files (docs/model.md §8): MCAP with JSON channels, a Foxglove scene, and a tolerant
reader.

``EpisodeWriter`` / ``record_episode`` write ``flockctl.trace.StepFrame`` s; ``read_episode``
loads a file back into an ``EpisodeTrace``, also one whose writer died mid-episode. The raw
``/flock/*`` channels are JSON; ``/scene`` is protobuf ``foxglove.SceneUpdate`` (foxglove-sdk's
messages and schema), each drone in its ``flockctl.palette`` colour.
"""

from flockctl.io.reader import (
    CorruptEpisodeError,
    EpisodeFileError,
    EpisodeNotFoundError,
    NotMcapError,
    RawMessage,
    iter_messages,
    read_episode,
)
from flockctl.io.scene import SceneBuilder, SceneStyle
from flockctl.io.schemas import (
    CONTROL_SCHEMA,
    CONTROL_TOPIC,
    FRAME_ID,
    METADATA_NAME,
    METRICS_SCHEMA,
    METRICS_TOPIC,
    REWARD_SCHEMA,
    REWARD_TOPIC,
    SCENE_ENCODING,
    SCENE_SCHEMA,
    SCENE_TOPIC,
    STATE_SCHEMA,
    STATE_TOPIC,
)
from flockctl.io.writer import EpisodeWriter, record_episode

__all__ = [
    "CONTROL_SCHEMA",
    "CONTROL_TOPIC",
    "FRAME_ID",
    "METADATA_NAME",
    "METRICS_SCHEMA",
    "METRICS_TOPIC",
    "REWARD_SCHEMA",
    "REWARD_TOPIC",
    "SCENE_ENCODING",
    "SCENE_SCHEMA",
    "SCENE_TOPIC",
    "STATE_SCHEMA",
    "STATE_TOPIC",
    "CorruptEpisodeError",
    "EpisodeFileError",
    "EpisodeNotFoundError",
    "EpisodeWriter",
    "NotMcapError",
    "RawMessage",
    "SceneBuilder",
    "SceneStyle",
    "iter_messages",
    "read_episode",
    "record_episode",
]
