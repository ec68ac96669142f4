"""The node entry points. Imported before any node module, so its numpy runs with one BLAS thread
(:func:`groot_perception.runtime.single_threaded_blas`)."""

from groot_perception.runtime import single_threaded_blas

single_threaded_blas()
