"""What every stage shares: the contracts between stages (:mod:`~horyon.core.contracts`), pose units
(:mod:`~horyon.core.units`) and the config helper (:mod:`~horyon.core.config`). Imports nothing above
``geometry``."""
