"""model"""

import lazy_loader

# wm.plants (this package's plants module) loads on first use, like wmcasadi's public names
__getattr__, __dir__, __all__ = lazy_loader.attach(__name__, submodules=["plants"])
