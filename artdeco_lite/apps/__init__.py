"""Applications built on the method and the toy world: the command line, the demo (main job), the reproduce table.
"""
