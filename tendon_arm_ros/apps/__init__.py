"""Applications on top of the nodes: the main job (``tendon-arm demo``), ``tendon-arm
watch`` and the benchmarks that run nodes over DDS.  They start and talk to the nodes;
no node imports them."""
