"""Adapters that put real 2D priors (MVDream) behind the :class:`artdeco_lite.guidance.Guidance` interface.
"""
