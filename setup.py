"""Install hydraulic_arc: pip on a machine without ROS, colcon (ament_python) on a rig."""

import glob

from setuptools import find_packages, setup

PACKAGE = 'hydraulic_arc'

setup(
    name=PACKAGE,
    version='0.1.0',
    description='Adaptive robust motion control of a hydraulic rotary servo axis (Yu & Qi 2014)',
    license='Apache-2.0',
    python_requires='>=3.10',
    # Only the package: test/ and benchmarks/ stay in the source tree.
    packages=find_packages(include=[PACKAGE, f'{PACKAGE}.*']),
    package_data={PACKAGE: ['py.typed', 'bags/msg/*/msg/*.msg']},
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', sorted(glob.glob('config/*.yaml') + glob.glob('config/*.json')
                                             + glob.glob('config/*.xml'))),
        (f'share/{PACKAGE}/launch', glob.glob('launch/*.py')),
    ],
    # rclpy and the ROS messages are deliberately absent: on a rig they come from the Jazzy
    # install (a pip copy would shadow it); without ROS, requirements-ros.txt brings wheels.
    # install_requires is what the nodes and `python -m hydraulic_arc demo` import.
    install_requires=['numpy>=1.26', 'PyYAML>=6.0', 'numba>=0.59', 'ruckig>=0.12', 'mcap>=1.2',
                      # wire.py uses mcap_ros2._dynamic (no public encoder): cap the minor.
                      'mcap-ros2-support>=0.5,<0.7'],
    extras_require={
        # The commissioning and study verbs (paper, montecarlo, identify, tune, bench,
        # analyze --plot): figures, identification and filters, the optimiser, Dask.
        'tools': ['scipy>=1.11', 'matplotlib>=3.6', 'optuna>=3.4', 'dask>=2023.9',
                  'distributed>=2023.9'],
        'test': ['pytest>=7', 'hypothesis>=6', 'rosbags>=0.10'],
    },
    zip_safe=True,
    entry_points={
        'console_scripts': [
            'controller_node = hydraulic_arc.nodes.controller_node:main',
            'actuator_sim_node = hydraulic_arc.nodes.actuator_sim_node:main',
            'recorder_node = hydraulic_arc.nodes.recorder_node:main',
            'udp_device = hydraulic_arc.hardware.udp_device:main',
        ],
    },
)
