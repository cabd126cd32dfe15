"""torch_ilqr: batched iterative LQR with balanced-truncation model reduction."""

from torch_ilqr import systems

__all__ = ["systems"]
__version__ = "0.1.0"
