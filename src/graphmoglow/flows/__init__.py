"""Invertible layers of the motion flows (Glow's step: ActNorm -> 1x1 conv -> affine coupling).

Every layer follows one contract (`flows.base`): ``forward(x, cond, state) -> (y, logdet,
state)`` maps data to latent and ``inverse(y, cond, state) -> (x, logdet, state)`` maps
back; ``logdet`` is log |det dy/dx| per frame (shape ``(B, T)``) in the forward direction
and its negative in the inverse direction; ``state`` is the explicit recurrent state (None
for the stateless ActNorm and 1x1 conv, which pass it through).  Tensors are
``(B, T, V, C)``: batch, frames, nodes, channels.  The *flat* layout (MoGlow) uses one node
holding all 3M pose channels; the *graph* layout uses the M skeleton joints as nodes with 3
channels each, so node identity survives every layer.  `FlowStep` and `Glow` chain layers
through the one `cascade`, in both directions.
"""

from .actnorm import ActNorm
from .base import FlowOutput, InvertibleLayer, LayerState, cascade
from .coupling import AffineCoupling
from .glow import FlowStep, Glow, gaussian_log_prob
from .invconv import InvConv1x1

__all__ = ["ActNorm", "AffineCoupling", "FlowOutput", "FlowStep", "Glow", "InvConv1x1", "InvertibleLayer",
           "LayerState", "cascade", "gaussian_log_prob"]
