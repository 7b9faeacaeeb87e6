"""memix-plugin-cut3r: the CUT3R backbone for memix.

* :mod:`memix_cut3r.model` — the model (no memix inside);
* :mod:`memix_cut3r.adapter` — the hook file (the only place memix meets the model);
* :mod:`memix_cut3r.plugin` — registration with memix (backbone and CLI commands).
"""

__version__ = "0.1.0"
