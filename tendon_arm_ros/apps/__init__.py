"""Applications on a stack session (``nodes/session.py``): the main job (``tendon-arm
demo``), the closed loop (``tendon-arm loop``), the path job both run, and ``tendon-arm
watch``.  They start and talk to the nodes; no node and no benchmark imports them."""
