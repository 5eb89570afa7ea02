"""Pictures and widgets: matplotlib/pyvista figures (headless-safe), field views, the voxel editor, the 2D SDS
playground. Imports pyvista / ipywidgets; the method's modules never import this subpackage.
"""
