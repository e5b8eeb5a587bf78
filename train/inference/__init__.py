"""Flying a trained policy, without training code: the float64 actor (:mod:`.actor`), loading a
policy (:mod:`.policy`) or a policy set (:mod:`.sets`), and the observation augmenters' runtime
half (:mod:`.augment`). The bench and training both build on this layer; importing it imports
neither torch nor stable-baselines3.
"""
