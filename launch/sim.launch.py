"""Launch ``sim_node`` with its parameters file, and optionally RViz2 and a command source.

    ros2 launch catheter_sim_ros sim.launch.py
    ros2 launch catheter_sim_ros sim.launch.py scene:=aortic_arch_II rviz:=true log_path:=runs/arch
    ros2 launch catheter_sim_ros sim.launch.py teleop:=script profile:=advance_twist
    ros2 launch catheter_sim_ros sim.launch.py haptic:=simulated profile:=advance_twist

Arguments (``ros2 launch catheter_sim_ros sim.launch.py --show-args``):
  scene       built-in scene name or scene YAML path (default ``carotid``)
  params_file sim_node parameters (default: the installed ``config/sim_node.yaml``)
  log_path    run-log bag directory to create (default: none)
  rviz        true: start RViz2 with the installed ``config/catheter_sim.rviz`` (default false)
  teleop      none | keyboard | script (default none); ``keyboard`` opens its own terminal via xterm
  profile     the command profile ``teleop:=script`` (or the simulated hand) plays (default advance_twist)
  haptic      none | bridge | simulated (default none): ``haptic_bridge`` for a haptic device on its default
              topics, or the bridge driven by ``haptic_sim_device``, a mass-spring hand replaying ``profile``

Keep DDS on this machine as everywhere else: export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a
ROS_DOMAIN_ID of your own before launching.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, LaunchConfigurationEquals
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = "catheter_sim_ros"


def generate_launch_description():
    share = FindPackageShare(PACKAGE)
    args = [
        DeclareLaunchArgument("scene", default_value="carotid",
                              description="built-in scene name or scene YAML path"),
        DeclareLaunchArgument("params_file",
                              default_value=PathJoinSubstitution([share, "config", "sim_node.yaml"]),
                              description="sim_node parameters file"),
        DeclareLaunchArgument("log_path", default_value="",
                              description="run-log directory to create (must not exist); empty: no log"),
        DeclareLaunchArgument("rviz", default_value="false", choices=["true", "false"],
                              description="start RViz2 with config/catheter_sim.rviz"),
        DeclareLaunchArgument("teleop", default_value="none", choices=["none", "keyboard", "script"],
                              description="command source to start beside the node"),
        DeclareLaunchArgument("profile", default_value="advance_twist",
                              description="profile for teleop:=script (built-in name or path)"),
        DeclareLaunchArgument("haptic", default_value="none", choices=["none", "bridge", "simulated"],
                              description="start haptic_bridge, optionally with the simulated device"),
    ]
    sim_node = Node(
        package=PACKAGE, executable="sim_node", name="catheter_sim", output="screen", emulate_tty=True,
        parameters=[LaunchConfiguration("params_file"),
                    {"scene": LaunchConfiguration("scene"), "log_path": LaunchConfiguration("log_path")}])
    rviz = Node(
        package="rviz2", executable="rviz2", name="rviz2", output="log",
        arguments=["-d", PathJoinSubstitution([share, "config", "catheter_sim.rviz"])],
        condition=IfCondition(LaunchConfiguration("rviz")))
    teleop_script = Node(
        package=PACKAGE, executable="teleop_script", name="catheter_teleop_script", output="screen",
        arguments=[LaunchConfiguration("profile")],
        condition=LaunchConfigurationEquals("teleop", "script"))
    teleop_keyboard = Node(
        package=PACKAGE, executable="teleop_keyboard", name="catheter_teleop_keyboard", output="screen",
        prefix="xterm -e", condition=LaunchConfigurationEquals("teleop", "keyboard"))
    haptic_on = PythonExpression(["'", LaunchConfiguration("haptic"), "' != 'none'"])
    haptic_bridge = Node(
        package=PACKAGE, executable="haptic_bridge", name="haptic_bridge", output="screen",
        condition=IfCondition(haptic_on))
    haptic_sim_device = Node(
        package=PACKAGE, executable="haptic_sim_device", name="haptic_sim_device", output="screen",
        parameters=[{"profile": LaunchConfiguration("profile")}],
        condition=LaunchConfigurationEquals("haptic", "simulated"))
    return LaunchDescription(args + [sim_node, rviz, teleop_script, teleop_keyboard, haptic_bridge,
                                     haptic_sim_device])
