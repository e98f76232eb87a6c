"""The rig as a ROS 2 participant on rmw_zenoh's wire conventions (docs/ros2.md): the
telemetry's samples as ROS 2 messages in CDR, under rmw_zenoh's key expressions, with its
liveliness tokens and attachments, and recordings in ROS 2's MCAP profile. No ROS install:
the types and CDR come from rosbags' typestore. Only heli_hil.telemetry (the live topics)
and the recorder (heli_hil.tools.recording) use it."""
