"""Python client of the HIL rig emulator's bench (target-rt + plant-emulator).

Modelled on the concepts of ASAM XIL's model access port (read, write, capture) without its
ceremony:

* :class:`Process` talks to one process's HTTP control plane: read and write parameters by
  name (the reply names the version and the cycle they take effect), read status and drive
  states, wait for conditions on live signals, arm captures and fetch them as numpy arrays
  (pandas optional), inject the plant's online faults.
* :class:`Rig` starts a private plant-emulator + target-rt pair (lockstep or realtime) on its own
  UDP bus port on loopback and gives a :class:`Process` for each.
* The pytest plugin (installed with the package) provides the ``rig`` fixture.

Everything is standard library plus numpy.
"""

from .client import Capture, HttpError, Process, WriteResult
from .rig import Rig, RigError, find_binary

__all__ = [
    "Capture",
    "HttpError",
    "Process",
    "Rig",
    "RigError",
    "WriteResult",
    "find_binary",
]
