"""World state and product storage. Not built yet."""
