"""flexasm.motion"""
