"""nesytamp: neuro-symbolic task-and-motion planning for robotic screw disassembly.

The forward working flow (perception -> symbolic state -> PDDL plan -> primitives -> verification)
and the backward learning flow (trace -> corrected samples -> durable buffers -> background
updates) of He et al., with a MuJoCo digital twin of the cell.
"""

__version__ = "0.1.0"
