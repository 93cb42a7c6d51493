"""Results: the result object of a solve and its file format, status codes, and strict JSON.
"""
