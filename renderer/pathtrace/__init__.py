"""Path-traced ground truth of the original plant (Mitsuba 3, optional extra ``[reference]``).

One idea per module: ``variant`` (importing Mitsuba, its llvm variant and libLLVM; pipeline/optional_extras.py says whether it can), ``bsdf``
(the leaf / bark surface of pipeline/leaf_model.py), ``integrator`` (the path tracer with the
camera-ray / bounce-ray split), ``scene`` (a Plant -> Mitsuba scene), ``sky`` (the lat-long sky
of a lighting choice, the daylight sun included), ``render`` (``render_reference``), ``metrics``
and ``compare`` (``compare_reference``), ``cli`` (``plantbake reference``). Only ``sky``,
``metrics`` and ``availability`` import without Mitsuba.
"""
