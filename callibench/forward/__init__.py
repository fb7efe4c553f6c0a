"""callibench.forward"""
