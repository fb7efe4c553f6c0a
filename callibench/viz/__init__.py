"""callibench.viz"""
