"""Demonstrations, PoWER/iPoWER/gPoWER, Algorithm 1, skill library; learner node and the peghole command line."""
