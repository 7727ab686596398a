"""Real-robot adapters behind the :mod:`graspstate.robot` protocols.

Each adapter imports its SDK lazily, so ``import graspstate.control`` works without ROS:
:mod:`~graspstate.control.adapters.xela` (XELA uSkin via the ``xela_server`` websocket) and
:mod:`~graspstate.control.adapters.hsr` (Toyota HSR gripper via ``hsrb_interface``).
"""
