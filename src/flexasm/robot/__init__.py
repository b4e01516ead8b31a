"""flexasm.robot"""
