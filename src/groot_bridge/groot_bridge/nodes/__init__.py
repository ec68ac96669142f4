"""The node entry points. Imported before any node module, so its numpy runs with one BLAS thread
(:func:`groot_common.runtime.single_threaded_blas`) and, under a supervisor, the process dies with it from the
start (:func:`groot_common.runtime.die_with_parent`)."""

from groot_common.runtime import die_with_parent, exit_quietly_on_interrupt, single_threaded_blas

single_threaded_blas()
die_with_parent()
exit_quietly_on_interrupt()
