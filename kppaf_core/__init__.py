"""kppaf's core, in pipeline order: ``objects`` (keypoint sets, meshes, symmetries), ``data`` (datasets,
rendering), ``learning`` (labels, network, training), ``inference`` (peaks, grouping, PnP), ``evaluation``
(metrics, scoring), with ``geometry``, ``config``, ``atomic``, ``hosts`` and ``reference`` shared by all, and
``cli``, the top layer (see ARCHITECTURE.md).

The library takes arrays and returns arrays; it never prints (it logs) and never imports viser or FastAPI;
only ``kppaf_core.cli`` does.
Units are millimetres throughout; poses are ``T_cam_obj`` (BOP's ``cam_R_m2c`` / ``cam_t_m2c``).
"""

__version__ = "0.1.0"
