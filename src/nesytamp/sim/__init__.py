"""MuJoCo digital twin of the screw-disassembly cell (arm, tool, battery pack, disturbances)."""
