"""gsom_env: mixed-autonomy traffic from micro to macro (Zhao & Yu), and RL environments on it.

Subpackages: ``micro`` (OVM ring simulator, trajectories), ``recon`` (Edie, driver attributes,
omega, fundamental diagrams), ``macro`` (GSOM / ARZ / LWR solvers), ``envs`` (Gymnasium envs),
``datasets`` (real-data loaders), ``experiments`` (paper reproductions).
"""

__version__ = "0.1.0"

# before anything can load an OpenMP runtime (torch, numba's thread pool): gsom_env/openmp.py
from .openmp import configure_wait as _configure_wait  # noqa: E402

_configure_wait()

try:  # registering needs only gymnasium; keep `import gsom_env` light otherwise
    from .envs import register_envs as _register

    _register()
except ImportError:  # pragma: no cover - gymnasium missing
    pass
