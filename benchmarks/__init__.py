"""The ies_bake benchmark harness (``python benchmarks/run.py``; see README.md here).

Loaded by ``run.py`` as the package ``ies_bake_benchmarks`` from this folder's path, never as a bare
``benchmarks`` or ``scenes`` that an unrelated installed module could shadow.
"""
