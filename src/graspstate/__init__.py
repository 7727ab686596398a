"""graspstate: human-centric grasp state assessment (Kobayashi et al.).

Learn a person's sense of "held just right" for a deformable object from a few
annotated grasp trials, then grip it with that force.

Boxes of the framework, one sub-package each: :mod:`graspstate.data` (trials and the
on-disk store), :mod:`graspstate.features` (u_t and labels), :mod:`graspstate.sim`
(simulated rig), :mod:`graspstate.video` and :mod:`graspstate.supervisor` (SG),
:mod:`graspstate.predictor` (GSP), :mod:`graspstate.control`, :mod:`graspstate.evaluation`.
"""

from graspstate.states import APPROPRIATE, EXCESSIVE, SLIDING, STATE_NAMES

__version__ = "0.1.0"

__all__ = ["APPROPRIATE", "EXCESSIVE", "SLIDING", "STATE_NAMES", "__version__"]
