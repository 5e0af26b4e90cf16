"""One place that makes a batch of envs (CPU worker processes, GPU, batched-cpu): :func:`make_vec_env`; and the
single CPU env with numpy in and out that passes gymnasium's ``check_env``: :func:`make_single_env`."""
