"""gsom_env: mixed-autonomy traffic from micro to macro (Zhao & Yu), and RL environments on it.

Subpackages: ``micro`` (OVM ring simulator, trajectories), ``recon`` (Edie, driver attributes,
omega, fundamental diagrams), ``macro`` (GSOM / ARZ / LWR solvers), ``envs`` (Gymnasium envs),
``datasets`` (real-data loaders), ``experiments`` (paper reproductions).
"""

__version__ = "0.1.0"

try:  # registering needs only gymnasium; keep `import gsom_env` light otherwise
    from .envs import register_envs as _register

    _register()
except ImportError:  # pragma: no cover - gymnasium missing
    pass
