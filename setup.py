from glob import glob

from setuptools import find_packages, setup

package_name = 'cdpm_fk'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools', 'numpy', 'numba', 'pyyaml', 'filterpy', 'mcap'],
    zip_safe=True,
    maintainer='cdpm_fk developers',
    maintainer_email='cdpm_fk@example.com',
    description='Forward kinematics of planar cable-driven parallel mechanisms '
                'by fusion of cable lengths and cable angles.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'fusion_node = cdpm_fk.ros.fusion_node:main',
            'fusion_lifecycle_node = cdpm_fk.ros.fusion_lifecycle_node:main',
            'sim_sensor_node = cdpm_fk.ros.sim_sensor_node:main',
            'accuracy_monitor = cdpm_fk.ros.accuracy_monitor:main',
            'record = cdpm_fk.tools.record:main',
            'replay = cdpm_fk.tools.replay:main',
            'calibrate = cdpm_fk.tools.calibrate:main',
        ],
    },
)
