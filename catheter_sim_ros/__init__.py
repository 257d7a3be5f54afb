"""catheter_sim_ros: Cosserat-rod catheter simulation (ROS-free physics core + ROS 2 adapters).

The physics layer (this package minus the ``*_node`` / teleop modules) needs only numpy, scipy
and PyYAML. Start with :class:`Simulation`; see DESIGN.md and the README for the layers.
"""
from .simulation import Simulation, State

__all__ = ["Simulation", "State"]
__version__ = "0.1.0"


def _register_gymnasium_env() -> None:
    """Register ``CatheterNav-v0`` (:mod:`catheter_sim_ros.nav_env`) where gymnasium is installed, so that
    ``gymnasium.make("catheter_sim_ros:CatheterNav-v0", ...)``, which imports this package, finds it; the
    environment's module itself is only imported when one is made."""
    try:
        import gymnasium
    except ImportError:
        return
    if "CatheterNav-v0" not in gymnasium.registry:
        gymnasium.register(id="CatheterNav-v0", entry_point="catheter_sim_ros.nav_env:CatheterNavEnv")


_register_gymnasium_env()
