"""callibench.sim"""
