"""callibench.metrics"""
