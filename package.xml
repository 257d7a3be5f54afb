<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>catheter_sim_ros</name>
  <version>0.1.0</version>
  <description>Cosserat-rod catheter navigation simulator (quasi-static Lagrangian rod in contact with implicit vessel walls) with a ROS 2 node and MCAP run logs.</description>
  <maintainer email="team@catheter-sim.invalid">catheter_sim_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <!-- launch/sim.launch.py; its rviz:=true needs rviz2, which is left out so that a headless install stays
       small (sudo apt install ros-jazzy-rviz2). -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- setup.py's install_requires without a rosdep key (install them with pip, as the README says:
       pip install "mcap>=1.6" "threadpoolctl>=3.0" "numba>=0.59"):
         mcap           run logs (MCAP writer and reader)
         threadpoolctl  limits BLAS threads; without it small products are many times slower on big machines
         numba          compiles the solver's kernels; without it the NumPy reference code runs, 3-5x slower
                        (a rosdep key for it was not confirmed, so it is installed with pip like the others)
       test/test_packaging.py checks that every install_requires entry is either a key here or in that line. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <!-- test-only, no rosdep key: pip install "mcap-ros2-support>=0.5" (the second, independent log reader) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
