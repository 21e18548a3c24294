"""graphmoglow: graph-based normalizing flows for human motion.

MoGlow (MG) and its graph variants SMG and STMG (Yin et al., "Graph-based Normalizing
Flow for Human Motion Generation and Reconstruction") as a library and a command-line
tool: prepare motion capture, train, generate under control, reconstruct missing
markers, evaluate.  See docs/ARCHITECTURE.md for the map of modules.
"""

__version__ = "0.1.0"
