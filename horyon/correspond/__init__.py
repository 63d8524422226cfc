"""Correspond stages (describe + match on the two crops), one per method: ``sift`` (SIFT†), ``xfeat``
(XFeat†) and ``horyon`` (the model's dense features, with XFeat† matches added inside the same masks:
:mod:`horyon.correspond.hybrid`); options in :mod:`horyon.correspond.config`, plain matchers in
:mod:`horyon.match`."""
