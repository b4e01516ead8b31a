"""Assembly-by-disassembly planning. Not built yet."""
