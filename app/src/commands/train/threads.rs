//! How a training run shares the machine's cores: worker threads per step, and candle's CPU
//! thread pool sized so that the workers' ops do not contend for it.

use super::TrainArgs;

/// The machine's cores (1 when unknown).
fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Training workers of a run: `--workers`, else one per core; never more than the samples
/// of a step (known here only for a new run: `--resume` keeps the recorded batch).
pub(super) fn workers(args: &TrainArgs) -> usize {
    let w = args.workers.unwrap_or_else(cores).max(1);
    if args.resume {
        w
    } else {
        w.min((args.batch_size * args.grad_accum).max(1))
    }
}

/// Threads each candle CPU op may use when `workers` training workers share `cores`: the
/// cores divided among the workers, at least one.
pub fn op_threads(cores: usize, workers: usize) -> usize {
    (cores / workers.max(1)).max(1)
}

/// Sizes candle's CPU thread pool for the run's workers, unless `CANDLE_NUM_THREADS` is set.
/// The pool is one per process and serves one op at a time: with two workers on two cores,
/// each op's threads spun while the other worker's op waited for the pool, and the `sim`
/// preset trained at 2.8 samples/s (full GeomVLA) against 5.9 with one thread per op.
///
/// Call it before any candle op and before the process starts a second thread (candle reads
/// the variable once, when its pool is first used).
pub fn share_cores(args: &TrainArgs) {
    if std::env::var_os("CANDLE_NUM_THREADS").is_some() {
        return;
    }
    let n = op_threads(cores(), workers(args));
    // SAFETY: called from `main` before any other thread exists, so nothing reads the
    // environment concurrently.
    unsafe { std::env::set_var("CANDLE_NUM_THREADS", n.to_string()) };
}

#[cfg(test)]
mod tests {
    use super::op_threads;

    #[test]
    fn workers_share_the_cores_among_their_ops() {
        assert_eq!(op_threads(2, 2), 1);
        assert_eq!(op_threads(2, 1), 2);
        assert_eq!(op_threads(16, 4), 4);
        assert_eq!(op_threads(16, 3), 5);
        // More workers than cores (or an unknown count) still leaves each op a thread.
        assert_eq!(op_threads(2, 8), 1);
        assert_eq!(op_threads(1, 0), 1);
    }
}
