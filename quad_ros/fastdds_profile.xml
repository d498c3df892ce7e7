<?xml version="1.0" encoding="UTF-8" ?>
<!-- quad_flight's default Fast DDS profile (quad_ros.common.default_ros_environment
     points FASTRTPS_DEFAULT_PROFILES_FILE here when the user has not chosen a file).
     One change from Fast DDS's defaults: reliable writers send their heartbeat every
     50 ms instead of every 3 s while something is unacknowledged. A sample lost in
     transport (a full shared-memory queue on a busy machine) is repaired only after a
     heartbeat and the reader's negative acknowledgement: at 3 s a lockstep loop waits
     that long, and a node that exits sooner takes the repair with it. Idle writers send
     no periodic heartbeat, so this costs nothing when nothing is pending. ROS QoS
     (reliability, history, depth, durability) still comes from each node. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="quad_flight_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
