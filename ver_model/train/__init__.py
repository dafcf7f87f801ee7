"""Training loops: perception (the environment encoder and its heads) and, later, navigation."""
