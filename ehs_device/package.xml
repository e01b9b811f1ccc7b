<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehs_device</name>
  <version>0.1.0</version>
  <description>The rig I/O box's side of the bridge protocol in portable C99 (docs/protocol.md): a library with no allocation and no OS calls, and a POSIX example device.</description>
  <maintainer email="ehs@example.org">EHS maintainers</maintainer>
  <license>Apache-2.0</license>
  <buildtool_depend>cmake</buildtool_depend>
  <export>
    <build_type>cmake</build_type>
  </export>
</package>
