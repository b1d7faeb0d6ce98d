"""The file and message formats every adapter shares, below them all: the CAN frame table
(:mod:`~cdmtool.formats.frames`), ROS 2 ``can_msgs/msg/Frame`` in CDR
(:mod:`~cdmtool.formats.can_msgs`) and the MCAP records cdmtool reads and writes
(:mod:`~cdmtool.formats.mcap_records`). They import nothing of cdmtool's but its errors and
interrupts: the drives, the run log and the readers build on them."""
