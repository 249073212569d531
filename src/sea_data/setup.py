from setuptools import find_packages, setup

package_name = 'sea_data'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # The parameter files live at the workspace root (config/); each package
        # installs its own so that `ros2 run` finds them from any directory.
        ('share/' + package_name + '/config', ['../../config/recorder.yaml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='SEA RL maintainers',
    maintainer_email='maintainers@sea-rl.org',
    description=(
        'Recording and reading episodes: the typestore, bag writer, recorder node, readers, the bag-to-Tensor'
        'Dict dataset and analyze.'
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder = sea_data.recorder_node:main',
            'analyze = sea_data.analyze:main',
            'export = sea_data.export:main',
            'identify = sea_common.aliases:sea_data_identify',  # moved to sea_lab
        ],
    },
)
