"""Reference controllers (AGDI, its ablations, PID, SE(3)), the closed-loop runner and tuning;
installed as ``quad_gym.baselines``."""
