"""One file per algorithm; importing this package registers them all."""

from policylab.algos import ppo  # noqa: F401
from policylab.algos import trpo  # noqa: F401
from policylab.algos import tnpg  # noqa: F401
from policylab.algos import reinforce  # noqa: F401
from policylab.algos import a2c  # noqa: F401
from policylab.algos import cem  # noqa: F401
