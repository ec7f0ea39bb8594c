//! A per-operation-kind profile of the CPU forward pass: wall time and calls per kind
//! (matmul, depthwise conv, layer norm, softmax, copies, …), off unless [`enable`]d, so the
//! benchmarks can say where a step's time goes (`--bench florence2_vision -- --profile`,
//! `--bench step -- --profile`).
//!
//! Kinds are timed at the call sites of the ops they name, exclusive of nested kinds; a run's
//! time outside every kind is what [`report`]'s caller measures around it minus the sum.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

static ENABLED: AtomicBool = AtomicBool::new(false);
static TOTALS: Mutex<BTreeMap<&'static str, (Duration, u64)>> = Mutex::new(BTreeMap::new());

thread_local! {
    /// Time spent in nested kinds of each open scope, to make the outer ones exclusive.
    static NESTED: RefCell<Vec<Duration>> = const { RefCell::new(Vec::new()) };
}

/// Turns profiling on or off (process-wide).
pub fn enable(on: bool) {
    ENABLED.store(on, Ordering::Relaxed);
}

/// Clears the totals.
pub fn reset() {
    if let Ok(mut t) = TOTALS.lock() {
        t.clear();
    }
}

/// `(kind, exclusive time, calls)`, longest first.
pub fn report() -> Vec<(&'static str, Duration, u64)> {
    let mut rows: Vec<_> = TOTALS
        .lock()
        .map(|t| t.iter().map(|(k, (d, n))| (*k, *d, *n)).collect())
        .unwrap_or_default();
    rows.sort_by_key(|r| std::cmp::Reverse(r.1));
    rows
}

/// [`report`] as a table beside the `wall` time of the run it covers, with the time outside
/// every kind as its last row.
pub fn report_table(wall: Duration) -> String {
    let rows = report();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let counted: f64 = rows.iter().map(|r| ms(r.1)).sum();
    let mut out = format!("  profile of one run ({:.1} ms wall):\n", ms(wall));
    for (kind, d, calls) in &rows {
        out += &format!(
            "    {kind:30} {:9.1} ms {:5.1} %  {calls:5} calls\n",
            ms(*d),
            100.0 * ms(*d) / ms(wall)
        );
    }
    let other = ms(wall) - counted;
    out += &format!(
        "    {:30} {other:9.1} ms {:5.1} %\n",
        "other (outside the kinds above)",
        100.0 * other / ms(wall)
    );
    out
}

/// Runs `f`, charging its time (less that of nested kinds) to `kind` when profiling is on.
pub fn time<T>(kind: &'static str, f: impl FnOnce() -> T) -> T {
    if !ENABLED.load(Ordering::Relaxed) {
        return f();
    }
    NESTED.with(|n| n.borrow_mut().push(Duration::ZERO));
    let start = Instant::now();
    let out = f();
    let total = start.elapsed();
    let nested = NESTED.with(|n| {
        let mut n = n.borrow_mut();
        let nested = n.pop().unwrap_or_default();
        if let Some(parent) = n.last_mut() {
            *parent += total;
        }
        nested
    });
    if let Ok(mut t) = TOTALS.lock() {
        let e = t.entry(kind).or_default();
        e.0 += total.saturating_sub(nested);
        e.1 += 1;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_kinds_are_charged_exclusively() {
        enable(true);
        reset();
        time("outer", || {
            time("inner", || std::thread::sleep(Duration::from_millis(40)));
        });
        enable(false);
        let r: BTreeMap<_, _> = report().into_iter().map(|(k, d, n)| (k, (d, n))).collect();
        let (outer, inner) = (r["outer"].0, r["inner"].0);
        assert!(inner >= Duration::from_millis(40));
        // Without the exclusion the outer scope would be charged the inner 40 ms too.
        assert!(outer < inner / 2, "{outer:?} vs {inner:?}");
        assert_eq!((r["outer"].1, r["inner"].1), (1, 1));
        time("off", || ());
        assert!(!report().iter().any(|(k, _, _)| *k == "off"));
    }
}
