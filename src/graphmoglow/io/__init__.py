"""Motion file formats: BVH (`graphmoglow.io.bvh`), MoGlow / Edinburgh npz (`graphmoglow.io.npz`)
and the sequence files that generate / reconstruct write (`graphmoglow.io.sequence`).

Readers return plain arrays and raise `graphmoglow.errors.InputFileError` (file and line)
for malformed input; `graphmoglow.prepare` turns what they return into training sets.
"""

from .bvh import BvhMotion, read_bvh, write_bvh
from .npz import read_moglow_npz

__all__ = ["BvhMotion", "read_bvh", "write_bvh", "read_moglow_npz"]
