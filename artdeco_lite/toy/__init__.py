"""The toy world: the stand-ins for Objaverse (procedural coarse shapes) and MVDream (styles, prompts,
the toy multi-view prior and its training, the judge). Not part of ART-DECO itself.
"""
