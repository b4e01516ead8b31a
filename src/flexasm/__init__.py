"""flexasm: flexible robotic assembly with intrinsic tactile sensing."""

__version__ = "0.1.0"
