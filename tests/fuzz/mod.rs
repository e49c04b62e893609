//! The harness of `tests/fuzz_parsers.rs`: a bounded, seeded mutation loop with a watchdog, and
//! the mutators (truncation at boundaries, byte flips, spans, random values in numeric fields).
//!
//! Every case has its own random stream (`ChaCha8Rng` seeded with the run's seed, stream = case
//! index), so one failing case replays alone: `RATRACK_FUZZ_SEED=<seed> RATRACK_FUZZ_ONLY=<case>`.
//!
//! Environment:
//! * `RATRACK_FUZZ_CASES`: cases per parser (default [`DEFAULT_CASES`]);
//! * `RATRACK_FUZZ_SECONDS`: run each parser this long instead (at least one case), random
//!   mutations only (case indices from [`RANDOM_CASES_FROM`]);
//! * `RATRACK_FUZZ_SEED`: the seed (default [`DEFAULT_SEED`], fixed, so CI is reproducible);
//! * `RATRACK_FUZZ_ONLY`: run just this case.
#![allow(dead_code)]

pub mod mcap;

use std::ops::Range;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub const DEFAULT_CASES: u64 = 10_000;
/// "ratrack" in ASCII.
pub const DEFAULT_SEED: u64 = 0x0072_6174_7261_636b;
/// One case may take this long before it counts as a hang (a debug build on a loaded 2-core
/// machine; a normal case takes well under 10 ms).
const CASE_TIMEOUT: Duration = Duration::from_secs(30);
/// The first case index of a timed run: past every enumerated case of [`mutate`].
pub const RANDOM_CASES_FROM: u64 = 1 << 32;

fn env_u64(name: &str) -> Option<u64> {
    let v = std::env::var(name).ok()?;
    let v = v.trim();
    let parsed = match v.strip_prefix("0x") {
        Some(hex) => u64::from_str_radix(hex, 16),
        None => v.parse(),
    };
    Some(parsed.unwrap_or_else(|_| panic!("{name}={v} is not a number")))
}

/// How many cases a test runs.
#[derive(Debug, Clone, Copy)]
pub struct Plan {
    pub seed: u64,
    pub cases: u64,
    pub seconds: Option<f64>,
    pub only: Option<u64>,
}

impl Plan {
    /// The plan from the environment; `share` scales the default case count (1.0 for a parser).
    pub fn from_env(share: f64) -> Self {
        let cases = env_u64("RATRACK_FUZZ_CASES").unwrap_or(DEFAULT_CASES);
        Self {
            seed: env_u64("RATRACK_FUZZ_SEED").unwrap_or(DEFAULT_SEED),
            cases: ((cases as f64 * share).ceil() as u64).max(1),
            seconds: std::env::var("RATRACK_FUZZ_SECONDS").ok().map(|s| {
                s.trim()
                    .parse()
                    .expect("RATRACK_FUZZ_SECONDS is not a number")
            }),
            only: env_u64("RATRACK_FUZZ_ONLY"),
        }
    }
}

/// What one case reports back.
pub enum Outcome {
    /// The parser accepted the input.
    Accepted,
    /// The parser refused it with an error that names the file.
    Rejected,
}

/// One case: its index, its random stream, and a note (what the input is) for the report.
pub struct Case {
    pub index: u64,
    pub rng: ChaCha8Rng,
    note: Arc<Mutex<String>>,
}

impl Case {
    /// Say what this case's input is (shown when the case panics, hangs or fails).
    pub fn note(&self, s: impl Into<String>) {
        *self.note.lock().unwrap_or_else(|e| e.into_inner()) = s.into();
    }
}

/// Check that an error message names the file (or origin) `name`.
pub fn named(msg: String, name: &str) -> Result<Outcome, String> {
    if msg.contains(name) {
        Ok(Outcome::Rejected)
    } else {
        Err(format!("the error does not name {name}: {msg}"))
    }
}

/// Run `body` for every case of `plan` on a worker thread: a panic or a failed check stops the
/// run with the seed, the case and its note; a case running longer than [`CASE_TIMEOUT`] is a
/// hang. Prints a one-line summary.
pub fn run<F>(name: &str, plan: Plan, mut body: F)
where
    F: FnMut(&mut Case) -> Result<Outcome, String> + Send + 'static,
{
    let note = Arc::new(Mutex::new(String::new()));
    let current = Arc::new(AtomicU64::new(0));
    let started = Arc::new(Mutex::new(Instant::now()));
    let done = Arc::new(AtomicBool::new(false));
    let t0 = Instant::now();
    let worker = {
        let (note, current, started, done) =
            (note.clone(), current.clone(), started.clone(), done.clone());
        std::thread::Builder::new()
            .name(format!("fuzz-{name}"))
            .spawn(move || -> Result<(u64, u64, u64), String> {
                let (mut accepted, mut rejected) = (0u64, 0u64);
                // A timed run (scripts/fuzz) skips the enumerated cases (every boundary, every
                // field), which the suite runs anyway: its indices start past them.
                let start = match (plan.only, plan.seconds) {
                    (Some(only), _) => only,
                    (None, Some(_)) => RANDOM_CASES_FROM,
                    (None, None) => 0,
                };
                let mut i = start;
                let result = loop {
                    let more = match (plan.only, plan.seconds) {
                        (Some(only), _) => i == only,
                        (None, Some(s)) => i == start || t0.elapsed().as_secs_f64() < s,
                        (None, None) => i < plan.cases,
                    };
                    if !more {
                        break Ok((i - start, accepted, rejected));
                    }
                    current.store(i, Ordering::SeqCst);
                    *started.lock().unwrap_or_else(|e| e.into_inner()) = Instant::now();
                    let mut rng = ChaCha8Rng::seed_from_u64(plan.seed);
                    rng.set_stream(i);
                    let mut case = Case {
                        index: i,
                        rng,
                        note: note.clone(),
                    };
                    case.note("");
                    let r = catch_unwind(AssertUnwindSafe(|| body(&mut case)));
                    let what = note.lock().unwrap_or_else(|e| e.into_inner()).clone();
                    match r {
                        Ok(Ok(Outcome::Accepted)) => accepted += 1,
                        Ok(Ok(Outcome::Rejected)) => rejected += 1,
                        Ok(Err(msg)) => break Err(format!("case {i}: {what}: {msg}")),
                        Err(p) => {
                            let msg = p
                                .downcast_ref::<String>()
                                .cloned()
                                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                                .unwrap_or_default();
                            break Err(format!("case {i}: {what}: panicked: {msg}"));
                        }
                    }
                    i += 1;
                };
                done.store(true, Ordering::SeqCst);
                result
            })
            .expect("spawn the fuzz worker")
    };
    let replay = format!(
        "replay with RATRACK_FUZZ_SEED={:#x} RATRACK_FUZZ_ONLY=<case>",
        plan.seed
    );
    while !done.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(20));
        let since = started.lock().unwrap_or_else(|e| e.into_inner()).elapsed();
        if !done.load(Ordering::SeqCst) && since > CASE_TIMEOUT {
            let i = current.load(Ordering::SeqCst);
            let what = note.lock().unwrap_or_else(|e| e.into_inner()).clone();
            // The worker is left running; the failed test ends the process soon after.
            panic!(
                "fuzz {name}: seed {:#x}: case {i} hangs (over {CASE_TIMEOUT:?}): {what}; {replay}",
                plan.seed
            );
        }
    }
    match worker.join() {
        Ok(Ok((n, accepted, rejected))) => eprintln!(
            "fuzz {name}: {n} cases in {:.1} s (seed {:#x}): {accepted} accepted, {rejected} rejected by name",
            t0.elapsed().as_secs_f64(),
            plan.seed
        ),
        Ok(Err(msg)) => panic!("fuzz {name}: seed {:#x}: {msg}; {replay}", plan.seed),
        Err(_) => panic!("fuzz {name}: the worker died; {replay}"),
    }
}

// ---------------------------------------------------------------------------------------------
// Inputs and mutations.

/// How a numeric field is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Num {
    /// A number written as text (labels, calib, JSON, CSV, TOML).
    Text,
    F32,
    U8,
    U16,
    U32,
    U64,
}

/// A valid input to mutate, with the offsets where records/lines/chunks begin and end and the
/// byte ranges of its numeric fields.
#[derive(Debug, Clone)]
pub struct Seed {
    pub name: String,
    pub bytes: Vec<u8>,
    /// Sorted, unique, including 0 and `bytes.len()`.
    pub boundaries: Vec<usize>,
    pub fields: Vec<(Range<usize>, Num)>,
}

impl Seed {
    pub fn new(
        name: &str,
        bytes: Vec<u8>,
        boundaries: Vec<usize>,
        fields: Vec<(Range<usize>, Num)>,
    ) -> Self {
        let mut b = boundaries;
        b.push(0);
        b.push(bytes.len());
        b.retain(|&x| x <= bytes.len());
        b.sort_unstable();
        b.dedup();
        Self {
            name: name.into(),
            bytes,
            boundaries: b,
            fields,
        }
    }

    /// A text input: boundaries at every line start and every token start, numeric fields
    /// wherever a number token stands.
    pub fn text(name: &str, text: &str) -> Self {
        let b = text.as_bytes();
        let mut bounds = Vec::new();
        for i in 0..b.len() {
            if b[i] == b'\n' {
                bounds.push(i + 1);
            }
            if i > 0 && b[i - 1].is_ascii_whitespace() && !b[i].is_ascii_whitespace() {
                bounds.push(i);
            }
        }
        let fields = number_tokens(b)
            .into_iter()
            .map(|r| (r, Num::Text))
            .collect();
        Self::new(name, b.to_vec(), bounds, fields)
    }

    /// A little-endian f32 array (a radar `.bin`): boundaries every 4 bytes, every value a field.
    pub fn f32s(name: &str, bytes: Vec<u8>) -> Self {
        let n = bytes.len();
        let fields = (0..n / 4).map(|k| (4 * k..4 * k + 4, Num::F32)).collect();
        Self::new(name, bytes, (0..=n).step_by(4).collect(), fields)
    }

    /// Line boundaries only (for "truncate at every line" enumeration).
    pub fn line_starts(&self) -> Vec<usize> {
        let mut v: Vec<usize> = self
            .bytes
            .iter()
            .enumerate()
            .filter(|(_, &c)| c == b'\n')
            .map(|(i, _)| i + 1)
            .collect();
        v.insert(0, 0);
        v
    }
}

/// Byte ranges of the number tokens of a text: a run of `[0-9.eE+-]` with a digit in it, not
/// glued to a word (`P2`, `delft_1`, `0x` stay whole).
pub fn number_tokens(b: &[u8]) -> Vec<Range<usize>> {
    let is_num = |c: u8| c.is_ascii_digit() || matches!(c, b'.' | b'e' | b'E' | b'+' | b'-');
    let is_word = |c: u8| c.is_ascii_alphanumeric() || c == b'_';
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let starts = (b[i].is_ascii_digit() || matches!(b[i], b'-' | b'+' | b'.'))
            && (i == 0 || !(is_word(b[i - 1]) || b[i - 1] == b'.'));
        if !starts {
            i += 1;
            continue;
        }
        let mut j = i;
        while j < b.len() && is_num(b[j]) {
            j += 1;
        }
        if b[i..j].iter().any(u8::is_ascii_digit) && (j == b.len() || !is_word(b[j])) {
            out.push(i..j);
        }
        i = j.max(i + 1);
    }
    out
}

/// Text a numeric field may be replaced with: the edge cases every parser must survive.
const TEXT_VALUES: &[&str] = &[
    "nan",
    "NaN",
    "-nan",
    "inf",
    "-inf",
    "+inf",
    "infinity",
    "Infinity",
    "1e309",
    "-1e309",
    "1e308",
    "-1.7976931348623157e308",
    "4.9e-324",
    "1e-400",
    "-0",
    "0",
    "-0.0",
    "0.0",
    "1",
    "-1",
    "2",
    "0.5",
    "-0.5",
    "1.0",
    "1.00",
    "1.5",
    "3",
    "7",
    "255",
    "256",
    "65535",
    "65536",
    "2147483647",
    "2147483648",
    "-2147483649",
    "4294967295",
    "4294967296",
    "-4294967296",
    "9007199254740993",
    "9223372036854775807",
    "9223372036854775808",
    "-9223372036854775809",
    "18446744073709551615",
    "18446744073709551616",
    "1e18",
    "1e20",
    "-1e20",
    "1e10",
    "10001",
    "-10001",
    "99999999999999999999999999999",
    "0x10",
    "1_000",
    "+1",
    "1.",
    "-.5",
    ".5",
    "1e",
    "e5",
    "--1",
    "1e+",
    "",
    " ",
    "null",
    "true",
    "\"1\"",
    "[]",
    "{}",
    "abc",
    "\u{661}\u{662}",
    "1,5",
    "1 2",
    "\t",
    "\n",
];

/// A random replacement for a text number.
pub fn text_value(rng: &mut ChaCha8Rng) -> String {
    match rng.random_range(0..4) {
        0 | 1 => TEXT_VALUES[rng.random_range(0..TEXT_VALUES.len())].to_string(),
        2 => {
            let exp = rng.random_range(-12i32..=24);
            let v = (rng.random::<f64>() * 2.0 - 1.0) * 10f64.powi(exp);
            if rng.random() {
                format!("{v}")
            } else {
                format!("{v:e}")
            }
        }
        _ => match rng.random_range(0..3) {
            0 => rng.random::<i64>().to_string(),
            1 => rng.random_range(-5i64..100).to_string(),
            _ => rng.random::<u32>().to_string(),
        },
    }
}

/// Random bytes for a binary field of `width` bytes holding `old`.
fn binary_value(rng: &mut ChaCha8Rng, kind: Num, old: &[u8], file_len: usize) -> Vec<u8> {
    let width = old.len();
    if kind == Num::F32 {
        let specials = [
            f32::NAN,
            -f32::NAN,
            f32::from_bits(0x7fc0_0001),
            f32::from_bits(0xff80_0001),
            f32::INFINITY,
            f32::NEG_INFINITY,
            -0.0,
            0.0,
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            1e-45,
            1e10,
            -1e10,
            10001.0,
            -1001.0,
            1e30,
        ];
        let v = match rng.random_range(0..3) {
            0 => specials[rng.random_range(0..specials.len())],
            1 => f32::from_bits(rng.random()),
            _ => (rng.random::<f32>() - 0.5) * 1e6,
        };
        return v.to_le_bytes().to_vec();
    }
    let mut o = [0u8; 8];
    o[..width.min(8)].copy_from_slice(&old[..width.min(8)]);
    let old = u64::from_le_bytes(o);
    let max = if width >= 8 {
        u64::MAX
    } else {
        (1u64 << (8 * width)) - 1
    };
    let v = match rng.random_range(0..10) {
        0 => 0,
        1 => 1,
        2 => max,
        3 => max - 1,
        4 => old.wrapping_add(1),
        5 => old.wrapping_sub(1),
        6 => old.wrapping_mul(2).wrapping_add(rng.random_range(0..16)),
        7 => rng.random_range(0..=256u64),
        8 => (file_len as u64)
            .wrapping_add(rng.random_range(0..3))
            .wrapping_sub(1),
        _ => rng.random(),
    } & max;
    v.to_le_bytes()[..width].to_vec()
}

/// Replace field `f` of `seed`'s bytes with a random value; returns the new bytes and a note.
pub fn replace_field(seed: &Seed, f: usize, rng: &mut ChaCha8Rng) -> (Vec<u8>, String) {
    let (range, kind) = seed.fields[f].clone();
    let mut out = Vec::with_capacity(seed.bytes.len() + 16);
    out.extend_from_slice(&seed.bytes[..range.start]);
    let note;
    if kind == Num::Text {
        let v = text_value(rng);
        note = format!(
            "{}: number {:?} at byte {} replaced by {v:?}",
            seed.name,
            String::from_utf8_lossy(&seed.bytes[range.clone()]),
            range.start
        );
        out.extend_from_slice(v.as_bytes());
    } else {
        let v = binary_value(rng, kind, &seed.bytes[range.clone()], seed.bytes.len());
        note = format!(
            "{}: {kind:?} at byte {} set to {v:02x?}",
            seed.name, range.start
        );
        out.extend_from_slice(&v);
    }
    out.extend_from_slice(&seed.bytes[range.end..]);
    (out, note)
}

/// The mutations every parser gets. Cases `0..B` truncate at every boundary `B` of every
/// seed, the next cases give every numeric field of every seed a random value, the rest mix
/// random mutations (one to three stacked).
pub fn mutate(seeds: &[Seed], index: u64, rng: &mut ChaCha8Rng) -> (Vec<u8>, String) {
    let i = usize::try_from(index).unwrap_or(usize::MAX);
    let n_bounds: usize = seeds.iter().map(|s| s.boundaries.len()).sum();
    let n_fields: usize = seeds.iter().map(|s| s.fields.len()).sum();
    if i < n_bounds {
        let mut k = i;
        for s in seeds {
            if k < s.boundaries.len() {
                let at = s.boundaries[k];
                return (
                    s.bytes[..at].to_vec(),
                    format!("{} truncated at byte {at}", s.name),
                );
            }
            k -= s.boundaries.len();
        }
    }
    if i < n_bounds + n_fields {
        let mut k = i - n_bounds;
        for s in seeds {
            if k < s.fields.len() {
                return replace_field(s, k, rng);
            }
            k -= s.fields.len();
        }
    }
    let seed = &seeds[rng.random_range(0..seeds.len())];
    let stack = match rng.random_range(0..10) {
        0..=5 => 1,
        6..=8 => 2,
        _ => 3,
    };
    let mut bytes = seed.bytes.clone();
    let mut notes = Vec::new();
    for _ in 0..stack {
        let note = random_mutation(seed, &mut bytes, rng);
        notes.push(note);
    }
    (bytes, format!("{}: {}", seed.name, notes.join(", then ")))
}

/// One random mutation of `bytes` (which started as `seed.bytes`; offsets are clamped).
fn random_mutation(seed: &Seed, bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) -> String {
    let len = bytes.len();
    let pos = |rng: &mut ChaCha8Rng, len: usize| {
        if len == 0 {
            0
        } else {
            rng.random_range(0..len)
        }
    };
    match rng.random_range(0..100) {
        // Truncation at a boundary, or just before/after one, or anywhere.
        0..=9 => {
            let b = seed.boundaries[rng.random_range(0..seed.boundaries.len())];
            let at = match rng.random_range(0..4) {
                0 => b.saturating_sub(1),
                1 => b + 1,
                2 => pos(rng, len + 1),
                _ => b,
            }
            .min(len);
            bytes.truncate(at);
            format!("truncated at {at}")
        }
        // A numeric field: a random value (in place when the length is unchanged).
        10..=39 if !seed.fields.is_empty() && bytes.len() == seed.bytes.len() => {
            let f = rng.random_range(0..seed.fields.len());
            let (b, note) = replace_field(
                &Seed {
                    bytes: bytes.clone(),
                    ..seed.clone()
                },
                f,
                rng,
            );
            *bytes = b;
            note
        }
        // Byte flips.
        10..=59 if len > 0 => {
            let n = rng.random_range(1..=4);
            let mut at = Vec::new();
            for _ in 0..n {
                let p = pos(rng, len);
                let mask = rng.random_range(1..=255u8);
                bytes[p] ^= mask;
                at.push(format!("{p}^{mask:#04x}"));
            }
            format!("flipped {}", at.join(" "))
        }
        // A special byte.
        60..=69 if len > 0 => {
            let specials = [
                0u8, 0xff, 0x7f, 0x80, b'\n', b'\r', b' ', b'"', b'{', b'-', b'9', b'.', b'e',
                b':', b',', 0xc3,
            ];
            let p = pos(rng, len);
            let v = specials[rng.random_range(0..specials.len())];
            bytes[p] = v;
            format!("byte {p} set to {v:#04x}")
        }
        // Delete a span (often a whole record or line: between two boundaries).
        70..=79 if len > 0 => {
            let (a, b) = span(seed, rng, len);
            bytes.drain(a..b);
            format!("deleted {a}..{b}")
        }
        // Duplicate a span (a record or line twice).
        80..=89 if len > 0 => {
            let (a, b) = span(seed, rng, len);
            let dup: Vec<u8> = bytes[a..b].to_vec();
            let at = b;
            bytes.splice(at..at, dup);
            format!("duplicated {a}..{b}")
        }
        // Insert random bytes.
        _ => {
            let p = pos(rng, len + 1);
            let n = rng.random_range(1..=8);
            let ins: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            bytes.splice(p..p, ins.iter().copied());
            format!("inserted {ins:02x?} at {p}")
        }
    }
}

/// A span to delete or duplicate: between two boundaries (a record or line) or random.
fn span(seed: &Seed, rng: &mut ChaCha8Rng, len: usize) -> (usize, usize) {
    let nb = seed.boundaries.len();
    if nb >= 2 && rng.random_bool(0.7) {
        let k = rng.random_range(0..nb - 1);
        let a = seed.boundaries[k].min(len);
        let b = seed.boundaries[(k + 1 + rng.random_range(0..2)).min(nb - 1)].min(len);
        (a, b.max(a))
    } else {
        let a = rng.random_range(0..len);
        let b = (a + rng.random_range(1..=16)).min(len);
        (a, b)
    }
}

/// Bytes as text for the in-memory text parsers: `None` when they are not UTF-8 (then the
/// test reads them from a file, where the reader reports the file).
pub fn as_text(b: &[u8]) -> Option<&str> {
    std::str::from_utf8(b).ok()
}

/// Write a case's input over the previous one. Not `fs::write`: on ext4, truncating a file to
/// zero and writing it again makes the close start a writeback (`auto_da_alloc`), which costs
/// milliseconds per case; overwriting and then setting the length does not.
pub fn write_file(
    path: impl AsRef<std::path::Path>,
    bytes: impl AsRef<[u8]>,
) -> std::io::Result<()> {
    use std::io::Write;
    let bytes = bytes.as_ref();
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)?;
    f.write_all(bytes)?;
    f.set_len(bytes.len() as u64)
}
