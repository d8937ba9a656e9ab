"""Episode datasets in the LeRobot v3.0 layout: writer, recorder, reader, sequence sampler.

Written with pyarrow and PyAV only; tools that read LeRobot v3.0 can open
them. Each episode is committed atomically, so a crash (kill -9 included)
loses at most the episode in progress. See :mod:`simreal.data.writer` for
the commit protocol and :mod:`simreal.data._layout` for the files.
"""

from simreal.data._errors import DatasetError
from simreal.data._layout import CODEBASE_VERSION, EpisodeRecord
from simreal.data._video import VideoCodec, choose_codec
from simreal.data.meta import ROBOT_TYPE, DatasetMeta
from simreal.data.reader import EpisodeDataset
from simreal.data.recorder import EpisodeRecorder, state_from_obs
from simreal.data.sampling import sample_sequences
from simreal.data.synthetic import synthetic_episode
from simreal.data.writer import DatasetWriter

__all__ = [
    "CODEBASE_VERSION",
    "ROBOT_TYPE",
    "DatasetError",
    "DatasetMeta",
    "DatasetWriter",
    "EpisodeDataset",
    "EpisodeRecord",
    "EpisodeRecorder",
    "VideoCodec",
    "choose_codec",
    "sample_sequences",
    "state_from_obs",
    "synthetic_episode",
]
