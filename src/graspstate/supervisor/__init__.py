"""The Supervisor Generator (paper §III-B): few-shot labelling of grasp videos."""
