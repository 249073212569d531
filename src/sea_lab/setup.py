from glob import glob

from setuptools import find_packages, setup

package_name = 'sea_lab'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # The study files live at the workspace root (config/experiments/).
        ('share/' + package_name + '/config/experiments', sorted(glob('../../config/experiments/*.yaml'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='SEA RL maintainers',
    maintainer_email='maintainers@sea-rl.org',
    description=(
        'Studies and comparisons on top of the agent: experiment, study reports, compare (in-process and '
        'through the graph), tune-pid, identify.'
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'experiment = sea_lab.experiment:main',
            'compare = sea_lab.compare:main',
            'tune-pid = sea_lab.tune_pid:main',
            'identify = sea_lab.identify:main',
            'transfer = sea_lab.transfer:main',
        ],
    },
)
