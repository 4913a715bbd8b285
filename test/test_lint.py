"""The code is ruff clean (ruff.toml), and the ROS-free layers do not import rclpy."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_ruff_clean():
    ruff = Path(sys.executable).parent / 'ruff'
    proc = subprocess.run([str(ruff if ruff.exists() else 'ruff'), 'check', '.'], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_model_hardware_tracking_are_free_of_ros():
    for folder in ('model', 'hardware', 'tracking', 'control'):
        for path in (ROOT / 'scan_ros' / folder).rglob('*.py'):
            text = path.read_text()
            assert 'import rclpy' not in text and 'from rclpy' not in text, path
