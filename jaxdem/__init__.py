"""jaxdem: a differentiable discrete element method in JAX."""
from . import xla_flags as _xla_flags

_xla_flags.apply()  # before any computation starts the CPU backend (see jaxdem.xla_flags)

from . import contact, geometry
from .engine import (Hooks, State, System, build, check, initial_forces, kinetic_energy, max_time_step, reallocate,
                     rollout, run, step)
from .errors import ConfigError, SimulationError
from .materials import MaterialTable, make_material_table, paper_materials, rayleigh_time_step
from .state import Particles, make_particles

__all__ = ["contact", "geometry", "State", "System", "build", "check", "Hooks", "initial_forces", "kinetic_energy",
           "max_time_step", "reallocate", "rollout", "run", "step", "ConfigError", "SimulationError",
           "MaterialTable", "make_material_table", "paper_materials", "rayleigh_time_step", "Particles",
           "make_particles"]
