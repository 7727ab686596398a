"""Grasp control: the force adjuster on the robot protocols, adapters and faults."""
