"""Views of a run: figures, the animation, the statechart picture and the live 3D view."""
