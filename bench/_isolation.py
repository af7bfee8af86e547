"""
Loopback-only ROS isolation for the benchmark scripts (set before rclpy loads).

Every benchmark process and its children run with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, a private ``ROS_DOMAIN_ID`` and
ROS logs under a temporary folder, and import this checkout's ``cdpm_fk``.
"""

import os
from pathlib import Path
import sys

REPO = Path(__file__).resolve().parent.parent


def isolate(domain_id, tmp):
    """Set the isolation variables for this process and its children."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    os.environ['ROS_HOME'] = str(Path(tmp) / 'ros_home')
    os.environ['ROS_LOG_DIR'] = str(Path(tmp) / 'ros_log')
    os.environ['PYTHONPATH'] = str(REPO) + os.pathsep + os.environ.get('PYTHONPATH', '')
    os.environ['PYTHONUNBUFFERED'] = '1'
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
