"""The node entry points. Imported before any node module, so its numpy runs with one BLAS thread
(:func:`groot_common.runtime.single_threaded_blas`)."""

from groot_common.runtime import single_threaded_blas

single_threaded_blas()
