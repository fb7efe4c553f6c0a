"""callibench.data"""
