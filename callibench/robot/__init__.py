"""callibench.robot"""
