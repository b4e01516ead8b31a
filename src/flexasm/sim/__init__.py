"""flexasm.sim"""
