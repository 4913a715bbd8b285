from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'scan_ros'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml') + glob('config/*.csv')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
        ('share/' + PACKAGE + '/urdf', glob('urdf/*.urdf')),       # scan_model urdf
        ('share/' + PACKAGE + '/rviz', glob('rviz/*.rviz')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='SCAN bench team',
    maintainer_email='scan-bench@example.org',
    description='Bench software for the SCAN continuum manipulator',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'scan_model = scan_ros.cli.scan_model:main',
            'model_node = scan_ros.nodes.model_node:main',
            'scan_demo = scan_ros.cli.demo:main',
            'virtual_bench = scan_ros.hardware.sim.virtual_bench:main',
            'sim_rig_node = scan_ros.nodes.sim_rig_node:main',
            'experiment_node = scan_ros.nodes.experiment_node:main',
            'bringup = scan_ros.nodes.bringup:main',
            'scan_report = scan_ros.cli.scan_report:main',
            'camera_node = scan_ros.nodes.camera_node:main',
            'camera_calibrate = scan_ros.cli.camera_calibrate:main',
            'camera_track = scan_ros.cli.camera_track:main',
            'tension_node = scan_ros.nodes.tension_node:main',
            'servo_node = scan_ros.nodes.servo_node:main',
            'servo_scan = scan_ros.cli.servo_scan:main',
            'shape_controller_node = scan_ros.nodes.shape_controller_node:main',
            'tension_probe = scan_ros.cli.tension_probe:main',
        ],
    },
)
