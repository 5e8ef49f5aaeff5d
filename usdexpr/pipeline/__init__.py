"""The paper's Fig. 1 as named steps, between the commands and the formats.

- :mod:`.settings`: :class:`~.settings.SynthesisSettings`, the one settings
  object (method, locality, interpolation, teeth examples, inference), each
  default declared once;
- :mod:`.build`: photos + points -> subject asset (offline, once);
- :mod:`.complete`: a frame's missing points from a tracked subset (sec. 10);
- :mod:`.map`: driver + subject -> shot stage, frame by frame (secs. 11-12);
- :mod:`.evaluate`: synthesis and propagation against ground truth;
- :mod:`.demo`: the sample end to end.

A step calls :mod:`usdexpr.core` for the maths and :mod:`usdexpr.io` for the
files; it never prints (progress goes through a callable the caller passes).
"""
