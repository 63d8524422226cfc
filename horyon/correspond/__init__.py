"""Correspond stages (describe + match on the two crops), one per method: ``sift`` (SIFT†), ``xfeat``
(XFeat†) and ``horyon`` (the model's dense features); options in :mod:`horyon.correspond.config`,
plain matchers in :mod:`horyon.match`."""
