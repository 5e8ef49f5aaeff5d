"""The sample subject generator: an ICT-FaceKit face rendered with pyrender, with ground truth.

Entry point: :func:`usdexpr.sample.generate.generate_sample`.
"""
