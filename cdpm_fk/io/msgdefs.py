"""
ROS 2 message definitions, type hashes and QoS texts that rosbag2 stores in a bag.

rosbag2's MCAP storage plugin writes one Schema record per message type: name
``pkg/msg/Type``, encoding ``ros2msg`` and as data the type's ``.msg`` text
followed by every type it depends on, each once, depth first, in sorted order
of the names as written in the referring file, each introduced by a line of 80
``=`` and a line ``MSG: pkg/Type`` (and preceded by an empty line).
:func:`full_text` composes that text from :data:`DEFINITIONS` with the same
rule.  The definitions here are the Jazzy ``.msg`` files' field lines without
their comments (a test compares them with the installed files when a ROS
install is present); the hashes are the Jazzy ``RIHS01`` type-description
hashes that rosbag2 writes as ``type_description_hash`` / ``topic_type_hash``.

No ROS import here: a bag is written and read without a ROS install.
"""

import re

__all__ = ['DEFINITIONS', 'TYPE_HASHES', 'JOINT_STATE', 'POSE_STAMPED',
           'POSE_WITH_COVARIANCE_STAMPED', 'full_text', 'dependencies', 'qos_profiles',
           'qos_yaml', 'INFINITE_DURATION']

JOINT_STATE = 'sensor_msgs/msg/JointState'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
POSE_WITH_COVARIANCE_STAMPED = 'geometry_msgs/msg/PoseWithCovarianceStamped'

#: Field lines of each .msg file (keyed as the referring files name them, pkg/Type).
DEFINITIONS = {
    'sensor_msgs/JointState': ('std_msgs/Header header\nstring[] name\nfloat64[] position\n'
                               'float64[] velocity\nfloat64[] effort\n'),
    'std_msgs/Header': 'builtin_interfaces/Time stamp\nstring frame_id\n',
    'builtin_interfaces/Time': 'int32 sec\nuint32 nanosec\n',
    'geometry_msgs/PoseStamped': 'std_msgs/Header header\nPose pose\n',
    'geometry_msgs/PoseWithCovarianceStamped': ('std_msgs/Header header\n'
                                                'PoseWithCovariance pose\n'),
    'geometry_msgs/PoseWithCovariance': 'Pose pose\nfloat64[36] covariance\n',
    'geometry_msgs/Pose': 'Point position\nQuaternion orientation\n',
    'geometry_msgs/Point': 'float64 x\nfloat64 y\nfloat64 z\n',
    'geometry_msgs/Quaternion': 'float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n',
}

#: RIHS01 type-description hashes of ROS 2 Jazzy.
TYPE_HASHES = {
    JOINT_STATE: 'RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e',
    POSE_STAMPED: 'RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8',
    POSE_WITH_COVARIANCE_STAMPED:
        'RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e',
}

_PRIMITIVE = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
              'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'}
# a field's type at the start of a line, before an optional [..] and the field name
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_DELIMITER = '=' * 80 + '\n'


def _short(type_name):
    """``pkg/msg/Type`` or ``pkg/Type`` -> ``pkg/Type``."""
    parts = type_name.split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        return parts[0] + '/' + parts[2]
    if len(parts) == 2:
        return type_name
    raise ValueError(f'message type {type_name!r}: expected pkg/msg/Type')


def dependencies(text, package):
    """Sorted names (``pkg/Type``) of the non-primitive field types of a .msg text."""
    deps = set()
    for match in _FIELD_TYPE.finditer(text):
        t = match.group(1)
        if t in _PRIMITIVE:
            continue
        deps.add(t if '/' in t else f'{package}/{t}')
    return sorted(deps)


def full_text(type_name, definitions=None):
    """
    Compose the schema text of ``type_name`` as rosbag2's MCAP plugin does.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type``.
    definitions : mapping str -> str, optional
        ``pkg/Type`` -> .msg text; default :data:`DEFINITIONS`.

    Returns
    -------
    str

    """
    defs = DEFINITIONS if definitions is None else definitions
    seen = set()

    def append(name, depth):
        if depth <= 0:
            raise ValueError(f'message type {type_name!r}: definitions nest too deep')
        try:
            text = defs[name]
        except KeyError:
            raise ValueError(f'message type {name!r}: no definition known') from None
        out = text
        for dep in dependencies(text, name.split('/')[0]):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + _DELIMITER + 'MSG: ' + dep + '\n' + append(dep, depth - 1)
        return out

    return append(_short(type_name), 50)


#: rosbag2's "infinite" duration (rmw's RMW_DURATION_INFINITE as sec / nsec).
INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}


def qos_profiles(*, reliability='reliable', durability='volatile'):
    """
    ``offered_qos_profiles`` of one publisher as rosbag2 (Jazzy, version 9) records it.

    A recorder learns a publisher's QoS from discovery, which carries no
    history: rosbag2 writes ``history: unknown`` and ``depth: 0``.

    Returns
    -------
    list of dict

    """
    return [{
        'history': 'unknown', 'depth': 0, 'reliability': reliability, 'durability': durability,
        'deadline': dict(INFINITE_DURATION), 'lifespan': dict(INFINITE_DURATION),
        'liveliness': 'automatic', 'liveliness_lease_duration': dict(INFINITE_DURATION),
        'avoid_ros_namespace_conventions': False,
    }]


def qos_yaml(profiles):
    """Return the profiles as the YAML text stored in the MCAP channel's metadata."""
    import yaml
    return yaml.safe_dump(list(profiles), default_flow_style=False, sort_keys=False).strip()
