from setuptools import find_packages, setup

package_name = 'sea_agent'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # The parameter files live at the workspace root (config/); each package
        # installs its own so that `ros2 run` finds them from any directory.
        ('share/' + package_name + '/config', ['../../config/agent.yaml', '../../config/pid_tuned.yaml',
                                             '../../config/pid_dob.yaml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='SEA RL maintainers',
    maintainer_email='maintainers@sea-rl.org',
    description=(
        'TorchRL PPO agent that learns SEA force tracking through the graph: the formulation, PPO, the PID b'
        'aseline, the trainer, evaluate and pid nodes, and the in-process environment.'
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'trainer = sea_agent.nodes.trainer_node:main',
            'evaluate = sea_agent.nodes.evaluate_node:main',
            'pid = sea_agent.nodes.pid_node:main',
            'tune-pid = sea_common.aliases:sea_agent_tune_pid',  # moved to sea_lab
            'compare = sea_common.aliases:sea_agent_compare',  # moved to sea_lab
            'experiment = sea_common.aliases:sea_agent_experiment',  # moved to sea_lab
        ],
    },
)
