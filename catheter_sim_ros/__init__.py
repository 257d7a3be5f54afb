"""catheter_sim_ros: Cosserat-rod catheter simulation (ROS-free physics core + ROS 2 adapters).

The physics layer (this package minus the ``*_node`` / teleop modules) needs only numpy, scipy
and PyYAML. Start with :class:`Simulation`; see DESIGN.md and the README for the layers.
"""
from .simulation import Simulation, State

__all__ = ["Simulation", "State"]
__version__ = "0.1.0"
