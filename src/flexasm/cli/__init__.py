"""flexasm.cli"""
