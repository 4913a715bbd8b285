"""Recording of runs: rosbag2-compatible MCAP segments plus per-step CSV/JSON tables.

ROS-free (``writer``, ``steps``, ``msgdefs``, ``reader``); the thin ROS side that feeds
the writer from subscriptions lives in ``ros_recorder``.
"""

from scan_ros.recording.msgdefs import DefinitionError, QosDescription, message_definition, qos_yaml
from scan_ros.recording.steps import StepLog, read_run_info, read_steps, write_run_info
from scan_ros.recording.writer import (
                                        RecordingError,
                                        SegmentedMcapWriter,
                                        merge_segments,
                                        segment_files,
)

__all__ = [
    'DefinitionError', 'QosDescription', 'RecordingError', 'SegmentedMcapWriter', 'StepLog',
    'merge_segments', 'message_definition', 'qos_yaml', 'read_run_info', 'read_steps',
    'segment_files', 'write_run_info',
]
