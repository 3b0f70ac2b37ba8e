"""Evaluation tools: in-process flights, the law comparison, the robustness campaign, plots.

Not part of the flight path: these import the simulator (``sim_bridge``) lazily, and the campaign's
Dask and pyarrow come from the ``campaign`` extra.
"""
