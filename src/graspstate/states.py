"""The three grasp states of Cui et al., as used by the paper, encoded 0/1/2."""

from typing import Final

SLIDING: Final = 0
APPROPRIATE: Final = 1
EXCESSIVE: Final = 2
STATE_NAMES: Final = ("sliding", "appropriate", "excessive")
N_STATES: Final = 3
