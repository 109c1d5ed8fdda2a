"""Build script for lpv_reduction_ros (ament_python package, also pip-installable).

The version is read from package.xml (single source of truth). Config YAML files live in the
top-level ``config/`` directory and are installed to ``share/lpv_reduction_ros/config``; from a
source tree or an editable install, :mod:`lpv_reduction_ros.resources` finds them in ``config/``.
"""

import glob
import os
import xml.etree.ElementTree as ET

from setuptools import find_packages, setup

PACKAGE_NAME = 'lpv_reduction_ros'
HERE = os.path.dirname(os.path.abspath(__file__))


def _version():
    root = ET.parse(os.path.join(HERE, 'package.xml')).getroot()
    return root.findtext('version').strip()


def _config_files(sub='', patterns=('*.yaml',)):
    # Relative paths (setuptools requires them); an empty config/ gives an empty list.
    return sorted(os.path.relpath(p, HERE) for pat in patterns for p in glob.glob(os.path.join(HERE, 'config', sub, pat)))


setup(
    name=PACKAGE_NAME,
    version=_version(),
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE_NAME]),
        ('share/' + PACKAGE_NAME, ['package.xml']),
        ('share/' + PACKAGE_NAME + '/config', _config_files()),
        ('share/' + PACKAGE_NAME + '/config/quick', _config_files('quick')),
        ('share/' + PACKAGE_NAME + '/config/quarter_car', _config_files('quarter_car', ('*.yaml', '*.json'))),
    ],
    python_requires='>=3.10',
    install_requires=[
        'numpy',
        'scipy',
        'cvxpy',
        'clarabel',
        'control',
        'slycot',
        'pyyaml',
        'matplotlib',
        'rosbags',
        'mcap',
        'mcap-ros2-support',
        'threadpoolctl',
    ],
    extras_require={
        'test': ['pytest', 'pytest-timeout', 'hypothesis'],
    },
    zip_safe=False,
    maintainer='lpv_reduction_ros maintainers',
    maintainer_email='maintainers@users.noreply.lpvreductionros.example',
    description='Fixed-structure model reduction and gain-scheduled control of LPV systems, '
                'with a ROS 2 node suite.',
    license='Apache-2.0',
    # Keep this a literal: test/test_packaging.py reads it with ast.
    entry_points={
        'console_scripts': [
            'lpv-analyse = lpv_reduction_ros.tools.analyse:main',
            'lpv-reduce = lpv_reduction_ros.tools.reduce:main',
            'lpv-synthesise = lpv_reduction_ros.tools.synthesise:main',
            'lpv-compare-bags = lpv_reduction_ros.tools.compare_bags:main',
            'lpv-demo = lpv_reduction_ros.tools.demo:main',
            'reduction_node = lpv_reduction_ros.nodes.reduction_node:main',
            'plant_node = lpv_reduction_ros.nodes.plant_node:main',
            'scheduling_node = lpv_reduction_ros.nodes.scheduling_node:main',
            'controller_node = lpv_reduction_ros.nodes.controller_node:main',
            'recorder_node = lpv_reduction_ros.nodes.recorder_node:main',
            'loop_node = lpv_reduction_ros.nodes.loop_node:main',
        ],
    },
)
