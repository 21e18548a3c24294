"""Invertible layers of the motion flows (Glow's step: ActNorm -> 1x1 conv -> affine coupling).

Every layer maps data to latent with ``forward(x, ...) -> (z, logdet)`` and back with
``inverse(z, ...) -> (x, logdet)``; ``logdet`` is the log |det dz/dx| per frame (shape
``(B, T)``) in the forward direction and its negative in the inverse direction.  Tensors are
``(B, T, V, C)``: batch, frames, nodes, channels.  The *flat* layout (MoGlow) uses one node
holding all 3M pose channels; the *graph* layout uses the M skeleton joints as nodes with 3
channels each, so node identity survives every layer.  The recurrent coupling extends the
API with an explicit state: ``forward(x, cond, state) -> (z, logdet, state)``.
"""

from .actnorm import ActNorm
from .coupling import AffineCoupling
from .glow import FlowStep, Glow, gaussian_log_prob
from .invconv import InvConv1x1

__all__ = ["ActNorm", "AffineCoupling", "FlowStep", "Glow", "InvConv1x1", "gaussian_log_prob"]
