"""The world-model pretraining stage, registered with LeRobot as policy type `psg_world_model`."""
