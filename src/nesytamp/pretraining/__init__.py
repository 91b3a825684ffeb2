"""The bridge from the twin to perception: oracle-labelled sensor data and what is made of it.

``datagen`` senses on the MuJoCo twin exactly as the task loop does and labels each input from
the twin's oracles; ``pretrain`` trains the perception models on that data (``nesytamp
pretrain``) and regenerates it beside shipped models; ``evaluate`` scores models on fresh data
per scenario (``nesytamp eval-perception``); ``cli`` holds those two commands. This is the one
package where perception meets the simulator: ``nesytamp.perception``, ``nesytamp.learning``
and ``nesytamp.execution`` import neither MuJoCo nor ``nesytamp.sim``, so they run unchanged on
a real cell.
"""
