//! A mutation harness on stable Rust for the readers: seeded mutators (bit flips, byte edits,
//! truncations, splices, zeroed ranges and, for MCAP, edits of record length and chunk size
//! fields) over a real file, each case run under a global allocator that refuses any single
//! allocation over 1 GiB (printing the case's seed first) and timed against a 10 s bound.
//! A case passes when the reader returns a value or an error that names the file.
#![allow(dead_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The largest single allocation a case may make.
pub const MAX_ALLOCATION: usize = 1 << 30;
/// The longest a case may take.
pub const MAX_CASE_TIME: Duration = Duration::from_secs(10);

/// The seed of the case being run (for the allocator's message).
static CASE_SEED: AtomicU64 = AtomicU64::new(u64::MAX);

/// `System`, refusing allocations over [`MAX_ALLOCATION`]: it writes the running case's seed
/// to stderr (without allocating) and returns null, which aborts the test binary.
pub struct BoundedAlloc;

fn write_stderr(bytes: &[u8]) {
    // SAFETY: writes `bytes.len()` bytes from a valid slice to file descriptor 2.
    unsafe {
        libc::write(2, bytes.as_ptr().cast(), bytes.len());
    }
}

/// A message in a stack buffer: formatting integers into it allocates nothing.
struct StackText {
    buf: [u8; 160],
    len: usize,
}

impl std::fmt::Write for StackText {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        let n = s.len().min(self.buf.len() - self.len);
        self.buf[self.len..self.len + n].copy_from_slice(&s.as_bytes()[..n]);
        self.len += n;
        Ok(())
    }
}

fn oversized(size: usize) {
    let mut text = StackText {
        buf: [0; 160],
        len: 0,
    };
    let _ = std::fmt::Write::write_fmt(
        &mut text,
        format_args!(
            "\nmutation harness: an allocation of {size} bytes (over 1 GiB) in case seed {}\n",
            CASE_SEED.load(Ordering::Relaxed)
        ),
    );
    write_stderr(&text.buf[..text.len]);
}

// SAFETY: forwards to `System` unchanged, except that it refuses (returns null for) requests
// over the bound, which `GlobalAlloc` allows.
unsafe impl GlobalAlloc for BoundedAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > MAX_ALLOCATION {
            oversized(layout.size());
            return std::ptr::null_mut();
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > MAX_ALLOCATION {
            oversized(layout.size());
            return std::ptr::null_mut();
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > MAX_ALLOCATION {
            oversized(new_size);
            return std::ptr::null_mut();
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Byte ranges of length fields a mutator may edit with plausible-looking sizes (for MCAP:
/// every record's 8-byte length and every chunk's uncompressed size).
pub type LengthFields = Vec<std::ops::Range<usize>>;

/// The 8-byte length fields of an MCAP file's records and its chunks' uncompressed sizes.
pub fn mcap_length_fields(bytes: &[u8]) -> LengthFields {
    const MAGIC: usize = 8;
    const CHUNK: u8 = 0x06;
    let mut out = Vec::new();
    let mut pos = MAGIC;
    while pos + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().expect("8 bytes"));
        out.push(pos + 1..pos + 9);
        if bytes[pos] == CHUNK && pos + 9 + 24 <= bytes.len() {
            // start time, end time, then the uncompressed size.
            out.push(pos + 9 + 16..pos + 9 + 24);
        }
        let Some(next) = (pos + 9).checked_add(len as usize) else {
            break;
        };
        pos = next;
    }
    out
}

/// What a mutator did, for failure messages.
pub fn mutate(original: &[u8], fields: &LengthFields, seed: u64) -> (Vec<u8>, String) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut b = original.to_vec();
    let n = b.len().max(1);
    let what = match rng.random_range(0..6) {
        0 => {
            let flips = rng.random_range(1..=8);
            for _ in 0..flips {
                let i = rng.random_range(0..n).min(b.len().saturating_sub(1));
                if let Some(x) = b.get_mut(i) {
                    *x ^= 1 << rng.random_range(0..8);
                }
            }
            format!("{flips} bit flips")
        }
        1 => {
            let edits = rng.random_range(1..=4);
            for _ in 0..edits {
                let i = rng.random_range(0..n).min(b.len().saturating_sub(1));
                let v = match rng.random_range(0..3) {
                    0 => 0,
                    1 => 0xff,
                    _ => rng.random(),
                };
                if let Some(x) = b.get_mut(i) {
                    *x = v;
                }
            }
            format!("{edits} byte edits")
        }
        2 => {
            let at = rng.random_range(0..n);
            b.truncate(at);
            format!("truncated to {at} bytes")
        }
        3 => {
            let from = rng.random_range(0..n);
            let len = rng.random_range(1..=4096.min(n - from.min(n - 1)));
            let to = rng.random_range(0..n);
            let piece: Vec<u8> = b[from.min(b.len())..(from + len).min(b.len())].to_vec();
            if rng.random_bool(0.5) {
                let end = (to + piece.len()).min(b.len());
                b[to.min(end)..end].copy_from_slice(&piece[..end - to.min(end)]);
                format!("{len} bytes from {from} copied over {to}")
            } else {
                let at = to.min(b.len());
                b.splice(at..at, piece);
                format!("{len} bytes from {from} inserted at {to}")
            }
        }
        4 => {
            let from = rng.random_range(0..n);
            let len = rng.random_range(1..=65536);
            let end = (from + len).min(b.len());
            b[from.min(end)..end].fill(0);
            format!("{len} bytes zeroed at {from}")
        }
        _ => match fields.get(rng.random_range(0..fields.len().max(1))) {
            Some(f) if f.end <= b.len() => {
                let old = u64::from_le_bytes(b[f.clone()].try_into().expect("8 bytes"));
                let new = match rng.random_range(0..5) {
                    0 => u64::MAX - rng.random_range(0..16),
                    1 => 1 << rng.random_range(20..63),
                    2 => old.wrapping_add(rng.random_range(1..64)),
                    3 => old.wrapping_sub(rng.random_range(1..64)),
                    _ => rng.random(),
                };
                b[f.clone()].copy_from_slice(&new.to_le_bytes());
                format!("length field at {} {old} -> {new}", f.start)
            }
            _ => {
                b.truncate(n / 2);
                format!("truncated to {} bytes", n / 2)
            }
        },
    };
    (b, what)
}

/// What a run of cases found.
#[derive(Debug, Default)]
pub struct RunReport {
    pub cases: u64,
    /// Cases the reader accepted (a value) rather than refused (an error).
    pub accepted: u64,
    pub failures: Vec<String>,
    pub elapsed: Duration,
}

impl RunReport {
    /// Cases per second.
    pub fn rate(&self) -> f64 {
        self.cases as f64 / self.elapsed.as_secs_f64().max(1e-9)
    }
}

/// Runs `cases` seeded mutations (seeds `first_seed..`) of `original` through `read`, which
/// gets the mutated bytes and returns `Ok` or an error message; errors must contain
/// `must_name` (the file's name). A panic, a case over [`MAX_CASE_TIME`] or an error that does
/// not name the file is a failure (with its seed and mutation); an allocation over 1 GiB
/// aborts with the seed.
pub fn run(
    original: &[u8],
    fields: &LengthFields,
    first_seed: u64,
    cases: u64,
    must_name: &str,
    mut read: impl FnMut(&[u8]) -> Result<(), String>,
) -> RunReport {
    let mut report = RunReport::default();
    let start = Instant::now();
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    for seed in first_seed..first_seed + cases {
        let (bytes, what) = mutate(original, fields, seed);
        CASE_SEED.store(seed, Ordering::Relaxed);
        let t = Instant::now();
        let r = std::panic::catch_unwind(AssertUnwindSafe(|| read(&bytes)));
        let took = t.elapsed();
        let fail = |why: String| format!("seed {seed} ({what}): {why}");
        match r {
            Err(p) => {
                let msg = p
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| p.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                report.failures.push(fail(format!("panicked: {msg}")));
            }
            Ok(Err(e)) if !e.contains(must_name) => {
                report
                    .failures
                    .push(fail(format!("the error does not name the file: {e}")));
            }
            Ok(Err(_)) => {}
            Ok(Ok(())) => report.accepted += 1,
        }
        if took > MAX_CASE_TIME {
            report.failures.push(fail(format!("took {took:?}")));
        }
        report.cases += 1;
    }
    std::panic::set_hook(hook);
    CASE_SEED.store(u64::MAX, Ordering::Relaxed);
    report.elapsed = start.elapsed();
    report
}

/// Reads mutated bytes: `Ok`, or the reader's error message.
pub type ReadFn = Box<dyn FnMut(&[u8]) -> Result<(), String>>;

/// A reader under test: its file's original bytes, the length fields a mutator may edit,
/// the file name its errors must carry, and the read.
pub struct Reader {
    pub name: &'static str,
    pub original: Vec<u8>,
    pub fields: LengthFields,
    pub must_name: &'static str,
    pub read: ReadFn,
}

/// The seeded set of `cargo test`: each reader reads its original, then survives `cases`
/// mutations (seeds from 0) and refuses at least one (a harness whose cases all parse would
/// be testing nothing).
pub fn seeded(readers: Vec<Reader>, cases: u64) {
    for mut r in readers {
        (r.read)(&r.original).unwrap_or_else(|e| panic!("{}: the original fails: {e}", r.name));
        let report = run(&r.original, &r.fields, 0, cases, r.must_name, &mut r.read);
        assert!(
            report.failures.is_empty(),
            "{}: {} of {} cases failed:\n{}",
            r.name,
            report.failures.len(),
            report.cases,
            report.failures.join("\n")
        );
        assert!(
            report.accepted < report.cases,
            "{}: every mutation was accepted",
            r.name
        );
    }
}

/// The long run: `GEOMVLA_MUTATION_CASES` cases per reader (default 100,000, seeds from
/// 2³²), printing each reader's cases/s and its first failures with their seeds.
pub fn long_run(readers: Vec<Reader>) {
    let cases = std::env::var("GEOMVLA_MUTATION_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let mut failed = Vec::new();
    for mut r in readers {
        let report = run(
            &r.original,
            &r.fields,
            1 << 32,
            cases,
            r.must_name,
            &mut r.read,
        );
        println!(
            "{}: {} cases in {:.1} s ({:.0} cases/s), {} accepted, {} failures",
            r.name,
            report.cases,
            report.elapsed.as_secs_f64(),
            report.rate(),
            report.accepted,
            report.failures.len()
        );
        for f in report.failures.iter().take(20) {
            println!("  {f}");
        }
        if !report.failures.is_empty() {
            failed.push(r.name);
        }
    }
    assert!(failed.is_empty(), "failures in {failed:?}");
}
