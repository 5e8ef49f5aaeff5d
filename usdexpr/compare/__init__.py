"""Image comparison and the render-test harness.

* :mod:`.imagediff`: statistics and idiff's pass/warn/fail verdict of an image pair (arrays);
* :mod:`.frames`: images and folders of frames compared on files, statistics lines, summaries;
* :mod:`.manifest`: render-test manifests (``rendertest.json`` / ``rendertest.toml``);
* :mod:`.rendertest`: running a manifest's cases and updating their references;
* :mod:`.report`: the HTML and JSON report of a run.
"""
