"""Meta Quest 3 hand tracking bridge, capture replay and reference bag recorder."""
