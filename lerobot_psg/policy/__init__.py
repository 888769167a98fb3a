"""The psg_jepa LeRobot policy: grounded JEPA encoder + OFT-style action-chunk head.

Only the config is imported here (it is what registers the type); LeRobot imports the modeling_ and processor_
modules by name when a psg_jepa policy is built."""
