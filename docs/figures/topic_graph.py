"""
Draw docs/figures/topic_graph.png, the README's topic graph (nodes and topics).

Run ``.venv/bin/python docs/figures/topic_graph.py``.  Nodes are the blue
rounded boxes, topics the white boxes (message type below the name); dashed
edges exist in simulation only, the dotted ones with ``use_filter`` only.
"""

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyBboxPatch  # noqa: E402

OUT = Path(__file__).resolve().with_suffix('.png')

NODE = dict(fc='#dbe9f7', ec='#1f5fa0', lw=1.6)
TOPIC = dict(fc='white', ec='#555555', lw=1.0)
EXTERNAL = dict(fc='#eeeeee', ec='#888888', lw=1.0, ls='--')

# name: (x, y, width, height, style, title, subtitle)
BOXES = {
    'drivers': (1.3, 4.3, 2.3, 1.0, EXTERNAL, 'your drivers',
                'reel encoders,\ncable-angle sensors'),
    'sim': (1.3, 1.9, 2.3, 1.0, NODE, 'sim_sensor_node', 'simulated robot'),
    'lengths': (4.6, 4.8, 2.6, 0.75, TOPIC, 'cable_lengths', 'sensor_msgs/JointState'),
    'angles': (4.6, 3.6, 2.6, 0.75, TOPIC, 'cable_angles', 'sensor_msgs/JointState'),
    'truth': (4.6, 1.2, 2.6, 0.75, TOPIC, 'ground_truth', 'geometry_msgs/PoseStamped'),
    'fusion': (7.8, 4.2, 2.1, 1.0, NODE, 'fusion_node', 'pose estimate'),
    'monitor': (7.8, 1.6, 2.1, 1.0, NODE, 'accuracy_monitor', 'error vs ground truth'),
    'pose': (11.0, 5.3, 2.9, 0.75, TOPIC, 'pose', 'geometry_msgs/\nPoseWithCovarianceStamped'),
    'odom': (11.0, 4.1, 2.9, 0.75, TOPIC, 'odom', 'nav_msgs/Odometry'),
    'diag': (11.0, 2.6, 2.9, 0.75, TOPIC, '/diagnostics', 'diagnostic_msgs/DiagnosticArray'),
    'users': (14.0, 4.7, 2.0, 1.1, EXTERNAL, 'your stack',
              'controller,\nrobot_localization,\nRViz'),
}

# (from, to, style): '-' always, '--' simulation only, ':' with use_filter only
EDGES = [
    ('drivers', 'lengths', '-'), ('drivers', 'angles', '-'),
    ('sim', 'lengths', '--'), ('sim', 'angles', '--'), ('sim', 'truth', '--'),
    ('lengths', 'fusion', '-'), ('angles', 'fusion', '-'),
    ('fusion', 'pose', '-'), ('fusion', 'odom', ':'), ('fusion', 'diag', '-'),
    ('pose', 'users', '-'), ('odom', 'users', ':'),
    ('truth', 'monitor', '--'), ('pose', 'monitor', '--'), ('angles', 'monitor', '--'),
    ('monitor', 'diag', '--'),
]


def _anchor(box, toward):
    """Point on the border of ``box`` facing the centre of ``toward``."""
    x, y, w, h = BOXES[box][:4]
    tx, ty = BOXES[toward][:2]
    dx, dy = tx - x, ty - y
    if abs(dx) * h >= abs(dy) * w:                         # leaves by a vertical side
        return x + (w / 2 if dx > 0 else -w / 2), y + dy * (w / 2) / max(abs(dx), 1e-9)
    return x + dx * (h / 2) / max(abs(dy), 1e-9), y + (h / 2 if dy > 0 else -h / 2)


def main():
    """Draw the figure and write it beside this script."""
    fig, ax = plt.subplots(figsize=(13.5, 5.6), dpi=110)
    ax.set_xlim(0, 15.2)
    ax.set_ylim(0.3, 6.0)
    ax.axis('off')
    for x, y, w, h, style, title, sub in BOXES.values():
        ax.add_patch(FancyBboxPatch((x - w / 2, y - h / 2), w, h,
                                    boxstyle='round,pad=0.02,rounding_size=0.15', **style))
        ax.text(x, y + (0.12 if sub else 0) + 0.05 * sub.count('\n'), title, ha='center',
                va='bottom' if sub else 'center', fontsize=11.5, weight='bold',
                family='monospace' if style is not EXTERNAL else 'sans-serif')
        if sub:
            ax.text(x, y + 0.08 + 0.05 * sub.count('\n'), sub, ha='center', va='top',
                    fontsize=8.8, color='#333333')
    for a, b, ls in EDGES:
        p, q = _anchor(a, b), _anchor(b, a)
        ax.annotate('', xy=q, xytext=p,
                    arrowprops=dict(arrowstyle='-|>', lw=1.3, ls={'-': '-', '--': '--',
                                                                  ':': ':'}[ls],
                                    color='#1f5fa0' if ls == '-' else '#777777',
                                    shrinkA=2, shrinkB=2, mutation_scale=14))
    ax.text(4.6, 2.65, '(accuracy_monitor also reads both sensor topics\n'
            'for its lengths-only / angles-only baselines)', ha='center', va='center',
            fontsize=8.3, color='#555555', style='italic')
    ax.plot([], [], color='#1f5fa0', lw=1.3, label='on the robot')
    ax.plot([], [], color='#777777', lw=1.3, ls='--',
            label='simulation (make demo, sim.launch.py)')
    ax.plot([], [], color='#777777', lw=1.3, ls=':', label='with use_filter:=true')
    ax.legend(loc='lower right', fontsize=9, frameon=False)
    ax.set_title('cdpm_fk topic graph: blue = nodes of this package, white = topics '
                 '(all names relative, remappable)', fontsize=11)
    fig.tight_layout()
    fig.savefig(OUT)
    print(f'wrote {OUT}')


if __name__ == '__main__':
    main()
