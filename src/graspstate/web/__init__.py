"""The human survey of §IV-C-4: participants watch trial videos and rate each grasp."""
