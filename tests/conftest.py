import os

# Rendering tests draw offscreen; no display is needed or opened.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
