"""MuJoCo 88-key piano with two Shadow Hands, songs, IK prior, piano_sim node and policy server."""
