"""
Recordings as rosbag2 directories with MCAP storage, read and written without ROS.

:func:`read_recording` / :func:`write_recording` (:mod:`cdpm_fk.io.bag`) are the
entry points; :mod:`cdpm_fk.io.mcap_file` is the MCAP layer,
:mod:`cdpm_fk.io.msgdefs` the message definitions and QoS texts rosbag2 stores.
Format and usage: docs/recording.md.
"""

from .bag import read_bag, read_recording, Recording, write_bag, write_recording

__all__ = ['Recording', 'read_recording', 'write_recording', 'read_bag', 'write_bag']
