"""What every stage shares, at the bottom of the import graph (it imports only :mod:`horyon.errors`):
the value types (:mod:`~horyon.core.frame`: ``Intrinsics``, ``RGBDFrame``; :mod:`~horyon.core.mesh`:
``Mesh``), the contracts between stages (:mod:`~horyon.core.contracts`), pose units
(:mod:`~horyon.core.units`) and the config helper (:mod:`~horyon.core.config`)."""
