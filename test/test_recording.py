"""Recording: rosbag2-style MCAP segments, message definitions, crash safety, ROS recorder."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages

from scan_ros.recording import (
    DefinitionError,
    QosDescription,
    SegmentedMcapWriter,
    StepLog,
    merge_segments,
    message_definition,
    qos_yaml,
    read_steps,
    segment_files,
)
from scan_ros.recording.msgdefs import DELIMITER, field_dependencies

ROOT = Path(__file__).resolve().parent.parent


def _share(pkg: str, name: str) -> str:
    for prefix in os.environ['AMENT_PREFIX_PATH'].split(os.pathsep):
        path = Path(prefix) / 'share' / pkg / 'msg' / f'{name}.msg'
        if path.exists():
            return path.read_text()
    raise AssertionError(f'{pkg}/{name} not installed')


def test_definition_has_every_dependency_once_in_rosbag2_form():
    text = message_definition('visualization_msgs/msg/MarkerArray')
    assert text.startswith(_share('visualization_msgs', 'MarkerArray'))
    blocks = text.split('\n' + DELIMITER)
    names = [b.split('\n', 1)[0] for b in blocks[1:]]
    assert all(n.startswith('MSG: ') for n in names)
    names = [n[5:] for n in names]
    assert len(names) == len(set(names))
    for needed in ('visualization_msgs/Marker', 'std_msgs/Header', 'builtin_interfaces/Time',
                   'geometry_msgs/Pose', 'geometry_msgs/Point', 'std_msgs/ColorRGBA',
                   'builtin_interfaces/Duration', 'visualization_msgs/UVCoordinate',
                   'sensor_msgs/CompressedImage', 'visualization_msgs/MeshFile'):
        assert needed in names
    # each block is that type's own .msg text
    for block in blocks[1:]:
        head, body = block.split('\n', 1)
        pkg, name = head[5:].split('/')
        assert body == _share(pkg, name)


def test_dependencies_parse_arrays_constants_and_package_context():
    text = 'uint8 OK=0\nPoint[] points  # comment\nstd_msgs/Header header\nstring<=5 s\n' \
           'float64[9] k\n# Pose p\n'
    assert field_dependencies(text, 'geometry_msgs') == ['geometry_msgs/Point',
                                                          'std_msgs/Header']


def test_definition_errors_are_one_line():
    with pytest.raises(DefinitionError, match='no definition of nope_msgs/msg/Thing'):
        message_definition('nope_msgs/msg/Thing')
    with pytest.raises(DefinitionError, match='not of the form'):
        message_definition('JointState')


def test_qos_yaml_is_rosbag2_version_9_form():
    text = qos_yaml([QosDescription(reliability='best_effort', depth=5,
                                    deadline_ns=9223372036854775807)])
    [item] = yaml.safe_load(text)
    assert item['history'] == 'keep_last' and item['depth'] == 5
    assert item['reliability'] == 'best_effort' and item['durability'] == 'volatile'
    assert item['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert item['lifespan'] == {'sec': 0, 'nsec': 0}
    assert item['liveliness'] == 'system_default'
    assert item['avoid_ros_namespace_conventions'] is False
    assert qos_yaml([]) == ''


def _joint_state(i: int):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    msg = JointState(name=['cable_a', 'cable_b'], effort=[0.5 * i, 0.0])
    msg.header.stamp.sec = i
    msg.header.frame_id = 'scan_base'
    return msg, serialize_message(msg)


def test_segments_and_merged_file_read_back(tmp_path):
    from geometry_msgs.msg import PointStamped
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    qos = qos_yaml([QosDescription(reliability='best_effort', depth=5)])
    writer = SegmentedMcapWriter(tmp_path, metadata={'protocol': 'test'})
    sent = []
    for step in range(3):
        writer.start_segment(f'step{step:03d}', {'step': str(step)})
        for k in range(4):
            i = step * 4 + k
            msg, data = _joint_state(i)
            writer.write('/scan/cable/tension', 'sensor_msgs/msg/JointState', data,
                         log_time_ns=1_000_000_000 + i, qos_profiles=qos)
            point = PointStamped()
            point.point.x = float(i)
            writer.write('/scan/camera/tip', 'geometry_msgs/msg/PointStamped',
                         serialize_message(point), log_time_ns=1_000_000_000 + i)
            sent.append(i)
    merged = writer.close()
    assert merged == tmp_path / 'run.mcap'
    segs = segment_files(tmp_path)
    assert [p.name for p in segs] == ['0000_step000.mcap', '0001_step001.mcap',
                                      '0002_step002.mcap']
    assert not list((tmp_path / 'segments').glob('*.part'))

    for path in [*segs, merged]:
        with open(path, 'rb') as f:
            reader = make_reader(f)
            assert reader.get_header().profile == 'ros2'
            summary = reader.get_summary()
            schemas = {s.name: s for s in summary.schemas.values()}
            assert set(schemas) == {'sensor_msgs/msg/JointState', 'geometry_msgs/msg/PointStamped'}
            assert all(s.encoding == 'ros2msg' for s in schemas.values())
            assert schemas['sensor_msgs/msg/JointState'].data.decode() == \
                message_definition('sensor_msgs/msg/JointState')
            chans = {c.topic: c for c in summary.channels.values()}
            assert all(c.message_encoding == 'cdr' for c in chans.values())
            assert yaml.safe_load(chans['/scan/cable/tension'].metadata['offered_qos_profiles']
                                  )[0]['reliability'] == 'best_effort'

    # the merged file decodes with the embedded definitions alone, and with rclpy
    efforts = []
    for m in read_ros2_messages(str(merged), topics=['/scan/cable/tension']):
        efforts.append(m.ros_msg.effort[0])
        assert m.ros_msg.header.frame_id == 'scan_base'
    assert efforts == [0.5 * i for i in sent]
    with open(merged, 'rb') as f:
        raw = [m.data for _, c, m in make_reader(f).iter_messages(topics=['/scan/cable/tension'])]
    assert deserialize_message(raw[5], JointState).effort[0] == 2.5
    assert writer.close() == merged  # idempotent


def test_merge_after_crash_uses_finished_segments(tmp_path):
    writer = SegmentedMcapWriter(tmp_path)
    writer.start_segment('a')
    writer.write('/scan/x', 'sensor_msgs/msg/JointState', _joint_state(1)[1], log_time_ns=1)
    writer.start_segment('b')  # finishes 'a'; 'b' stays a .part like after kill -9
    writer.write('/scan/x', 'sensor_msgs/msg/JointState', _joint_state(2)[1], log_time_ns=2)
    merged = merge_segments(tmp_path)
    msgs = list(read_ros2_messages(str(merged)))
    assert [m.ros_msg.effort[0] for m in msgs] == [0.5]


CRASH_WRITER = textwrap.dedent('''
    import sys, time
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from scan_ros.recording import SegmentedMcapWriter, StepLog
    run = sys.argv[1]
    writer = SegmentedMcapWriter(run)
    log = StepLog(run, ['step', 'tension_n'])
    for step in range(1000):
        writer.start_segment(f'step{step:03d}')
        for k in range(20):
            msg = JointState(name=['cable_a'], effort=[float(step)])
            writer.write('/scan/cable/tension', 'sensor_msgs/msg/JointState',
                         serialize_message(msg))
            time.sleep(0.002)
        log.append({'step': step, 'tension_n': float(step), 'shape': [[0.0, 1.0]]})
        writer.end_segment()
        print(step, flush=True)
''')


def test_kill_9_mid_run_leaves_readable_files(tmp_path):
    run = tmp_path / 'run'
    proc = subprocess.Popen([sys.executable, '-c', CRASH_WRITER, str(run)],
                            stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        done = -1
        deadline = time.monotonic() + 60
        while done < 3 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            done = int(line)
        assert done >= 3, 'writer did not get going'
        time.sleep(0.015)  # somewhere inside the next step
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    rows = read_steps(run)
    segs = segment_files(run)
    assert len(rows) >= done + 1
    # every step with a row has a finished, readable segment (at most the one in progress lost)
    assert len(segs) >= len(rows)
    for seg in segs:
        with open(seg, 'rb') as f:
            efforts = {m.effort[0] for m in (d for *_, d in make_reader(
                f, decoder_factories=[__import__('mcap_ros2.decoder').decoder.DecoderFactory()]
            ).iter_decoded_messages())}
        assert len(efforts) == 1
    csv_lines = (run / 'steps.csv').read_text().splitlines()
    assert csv_lines[0] == 'step,tension_n' and len(csv_lines) - 1 >= len(rows)
    # without run.mcap the reader goes through the finished segments
    from scan_ros.recording.reader import iter_decoded, iter_recording
    raw = list(iter_recording(run))
    assert len(raw) == 20 * len(segs) and raw[0].type_name == 'sensor_msgs/msg/JointState'
    assert [m.effort[0] for _, _, m in iter_decoded(run)][::20] == \
        [float(k) for k in range(len(segs))]
    merged = merge_segments(run)
    counts = [m.ros_msg.effort[0] for m in read_ros2_messages(str(merged))]
    assert len(counts) == 20 * len(segs)


def test_step_log_flushes_rows_and_skips_torn_line(tmp_path):
    log = StepLog(tmp_path, ['step', 'tip_x_m', 'ok'])
    log.append({'step': 0, 'tip_x_m': 0.001, 'ok': True, 'backbone': [[0, 0, 0]]})
    log.append({'step': 1, 'tip_x_m': float('nan'), 'ok': False})
    # readable before close
    assert [r['step'] for r in read_steps(tmp_path)] == [0, 1]
    assert read_steps(tmp_path)[1]['tip_x_m'] is None
    with open(tmp_path / 'steps.jsonl', 'a') as f:
        f.write('{"step": 2, "tip')
    assert len(read_steps(tmp_path)) == 2
    log.close()
    lines = (tmp_path / 'steps.csv').read_text().splitlines()
    assert lines == ['step,tip_x_m,ok', '0,0.001,True', '1,,False']


def test_ros_recorder_records_discovered_topics_with_offered_qos(ros_context, spin, tmp_path):
    from geometry_msgs.msg import PointStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from scan_ros.recording.ros_recorder import TopicRecorder

    pub_node = Node('talker', namespace='scan', context=ros_context)
    rec_node = Node('recorder', namespace='scan', context=ros_context)
    other = Node('elsewhere', namespace='other', context=ros_context)
    tension = pub_node.create_publisher(JointState, 'cable/tension', qos_profile_sensor_data)
    tip = pub_node.create_publisher(PointStamped, 'model/tip', 10)
    foreign = other.create_publisher(PointStamped, 'model/tip', 10)
    writer = SegmentedMcapWriter(tmp_path)
    recorder = TopicRecorder(rec_node, writer, rescan_period_s=0.2)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (pub_node, rec_node, other):
        ex.add_node(n)
    assert spin(ex, lambda: {'/scan/cable/tension', '/scan/model/tip'} <= set(recorder.topics),
                timeout_s=10)
    assert '/other/model/tip' not in recorder.topics
    # let the subscriptions match before publishing
    assert spin(ex, lambda: tension.get_subscription_count() > 0 and
                tip.get_subscription_count() > 0, timeout_s=10)
    for i in range(5):
        tension.publish(JointState(name=['cable_a'], effort=[float(i)]))
        p = PointStamped()
        p.point.z = 0.038 + i
        tip.publish(p)
        foreign.publish(p)
        spin(ex, lambda: False, timeout_s=0.05)
    assert spin(ex, lambda: recorder.counts.get('/scan/model/tip', 0) == 5 and
                recorder.counts.get('/scan/cable/tension', 0) == 5, timeout_s=10)
    recorder.stop()
    merged = writer.close()
    msgs = list(read_ros2_messages(str(merged)))
    by_topic = {}
    for m in msgs:
        by_topic.setdefault(m.channel.topic, []).append(m)
    assert [m.ros_msg.effort[0] for m in by_topic['/scan/cable/tension']] == [0, 1, 2, 3, 4]
    assert [m.ros_msg.point.z for m in by_topic['/scan/model/tip']] == \
        [0.038 + i for i in range(5)]
    qos = yaml.safe_load(by_topic['/scan/cable/tension'][0].channel.metadata[
        'offered_qos_profiles'])
    # discovery does not carry history depth (rosbag2 records the same): check the policies
    assert qos[0]['reliability'] == 'best_effort' and qos[0]['durability'] == 'volatile'
    qos = yaml.safe_load(by_topic['/scan/model/tip'][0].channel.metadata['offered_qos_profiles'])
    assert qos[0]['reliability'] == 'reliable'
    assert all(m.publish_time_ns > 0 for m in msgs)
    for n in (pub_node, rec_node, other):
        n.destroy_node()
