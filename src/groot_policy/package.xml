<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>groot_policy</name>
  <version>0.1.0</version>
  <description>GROOT policy: model, dataset, training, bag-to-dataset and the 20 Hz policy node.</description>
  <maintainer email="dev@groot-ros.invalid">groot-ros developers</maintainer>
  <license>MIT</license>

  <exec_depend>groot_common</exec_depend>
  <exec_depend>groot_perception</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-h5py</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- Not in rosdep: robomimic and lerobot-dataset, for the tests (pip, without their dependencies:
       requirements-nodeps.txt); pyarrow and av (PyAV), which groot_export writes parquet and mp4 with (pip:
       requirements.txt). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
