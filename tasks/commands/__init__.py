"""What the task commands share: the run management of train.py, evaluate.py and tasks/*/cli.py.

Fail-fast checks of flags and paths (`checks`) and of memory (`memory_fit`), one writer per
output folder (`run_lock`), runs built beside their output and swapped in (`staging`), run
folders read back with the command that rebuilds them (`run_folder`), what the evaluate
commands write and print (`report`), progress bars (`progress`) and the exit codes
(`exits`). The engine (`fapl_jax`) never imports this package.
"""
