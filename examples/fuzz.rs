//! Mutation fuzzing of the input paths (issue 9 item 7), without nightly
//! cargo-fuzz: seeds are mutated (bit flips, byte overwrites, inserted and
//! deleted runs, truncation, duplicated spans) by a deterministic PRNG and fed
//! to the code that reads untrusted input. Any panic, on any thread, is a
//! finding: a panic hook records it with the input that caused it.
//!
//! `cargo run --release --example fuzz -- TARGET SECONDS SEED_FILE [SURVEY]`
//! with TARGET one of
//! - `survey`: `Survey::read` on mutated CSV text (SEED_FILE a survey);
//! - `decode`: the prost decoders of every `pignav.v1` message on mutated
//!   message bytes (SEED_FILE an MCAP whose messages seed the bytes);
//! - `mcap`: the readers (`McapReader`, `scan`, the recovering reader, the
//!   summary and indexed readers) on mutated files (SEED_FILE a small MCAP);
//! - `process`: the whole `process` on mutated files (SEED_FILE a small run,
//!   SURVEY its survey).
//!
//! Prints the iterations run and the findings; exits 1 if anything panicked.
//! `tools/fuzz.sh` runs every target for a bounded time.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use prost::Message;

static PANICS: AtomicUsize = AtomicUsize::new(0);
static LAST_PANIC: Mutex<String> = Mutex::new(String::new());

/// xorshift64*: deterministic, seeded per iteration.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

/// One to four mutations of `seed`.
fn mutate(seed: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut d = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let n = d.len();
        match rng.below(7) {
            0 if n > 0 => {
                let i = rng.below(n);
                d[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                d[i] = rng.next() as u8;
            }
            2 => {
                let i = rng.below(n + 1);
                let k = 1 + rng.below(16);
                let ins: Vec<u8> = (0..k).map(|_| rng.next() as u8).collect();
                d.splice(i..i, ins);
            }
            3 if n > 0 => {
                let i = rng.below(n);
                let k = (1 + rng.below(64)).min(n - i);
                d.drain(i..i + k);
            }
            4 if n > 0 => d.truncate(rng.below(n)),
            5 if n > 1 => {
                let i = rng.below(n);
                let k = (1 + rng.below(256)).min(n - i);
                let span = d[i..i + k].to_vec();
                let j = rng.below(d.len() + 1);
                d.splice(j..j, span);
            }
            _ if n >= 8 => {
                // An interesting integer (0, max, sign flip) over 8 bytes.
                let i = rng.below(n - 7);
                let v: u64 = match rng.below(3) {
                    0 => 0,
                    1 => u64::MAX,
                    _ => 1 << 63,
                };
                d[i..i + 8].copy_from_slice(&v.to_le_bytes());
            }
            _ => {}
        }
    }
    d
}

/// One fuzz target: consumes an input, must not panic.
type Target<'a> = Box<dyn Fn(&[u8]) + 'a>;

fn run_one(input: &[u8], f: &dyn Fn(&[u8])) {
    let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(input)));
}

fn drain_mcap(path: &Path) {
    if let Ok(r) = pignav::io::McapReader::open(path) {
        for m in r.take(200_000) {
            let Ok(m) = m else { break };
            let _ = m.decode::<pignav::msg::ImuSample>();
        }
    }
    let _ = pignav::io::scan::scan(path);
    if let Ok(s) = pignav::io::read_summary(path)
        && let Ok(it) = pignav::io::IndexedMessages::open_with_summary(
            path,
            &s,
            &["/imu", "/odometer", "/marker_pass"],
            None,
            pignav::io::Order::Reverse,
        )
    {
        for m in it.take(200_000) {
            if m.is_err() {
                break;
            }
        }
    }
    let _ = pignav::io::read_metadata(path, "pignav.run");
}

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 4 {
        eprintln!("usage: fuzz survey|decode|mcap|process SECONDS SEED_FILE [SURVEY]");
        return std::process::ExitCode::from(2);
    }
    let target = args[1].as_str();
    let secs: u64 = args[2].parse().unwrap_or(60);
    let seed_path = PathBuf::from(&args[3]);
    let seed = std::fs::read(&seed_path).expect("seed file");
    let tmp = tempfile::tempdir().expect("temp dir");
    let work = tmp.path().join("input.mcap");
    let findings = tmp.path().join("last-panic-input");
    std::panic::set_hook(Box::new(|info| {
        PANICS.fetch_add(1, Ordering::SeqCst);
        if let Ok(mut s) = LAST_PANIC.lock() {
            *s = info.to_string();
        }
    }));
    // Seeds for `decode`: the payloads of the seed file's messages.
    let payloads: Vec<Vec<u8>> = if target == "decode" {
        pignav::io::McapReader::open(&seed_path)
            .expect("seed MCAP")
            .take(5000)
            .filter_map(|m| m.ok().map(|m| m.data.to_vec()))
            .collect()
    } else {
        vec![]
    };
    let survey = args.get(4).map(PathBuf::from);
    let f: Target<'_> = match target {
        "survey" => Box::new(|b: &[u8]| {
            let _ = pignav::markers::Survey::read(b);
        }),
        "decode" => Box::new(|b: &[u8]| {
            let _ = pignav::msg::ImuSample::decode(b);
            let _ = pignav::msg::OdometerSample::decode(b);
            let _ = pignav::msg::MarkerPass::decode(b);
            let _ = pignav::msg::NavState::decode(b);
            let _ = pignav::msg::MarkerResidual::decode(b);
        }),
        "mcap" => Box::new(|b: &[u8]| {
            std::fs::write(&work, b).expect("write");
            drain_mcap(&work);
        }),
        "process" => {
            let survey = survey.clone().expect("process needs SURVEY");
            let out = tmp.path().join("out.mcap");
            Box::new(move |b: &[u8]| {
                std::fs::write(&work, b).expect("write");
                let opts = pignav::pipeline::process::ProcessOptions {
                    force: true,
                    quiet: true,
                    ..Default::default()
                };
                let _ = pignav::pipeline::process::process(&work, &survey, Some(&out), &opts);
            })
        }
        t => {
            eprintln!("unknown target {t}");
            return std::process::ExitCode::from(2);
        }
    };
    let start = Instant::now();
    let mut n = 0u64;
    let mut found = 0usize;
    while start.elapsed() < Duration::from_secs(secs) {
        n += 1;
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ n.wrapping_mul(0xbf58_476d_1ce4_e5b9));
        let base: &[u8] = if payloads.is_empty() {
            &seed
        } else {
            &payloads[rng.below(payloads.len())]
        };
        let input = mutate(base, &mut rng);
        let before = PANICS.load(Ordering::SeqCst);
        run_one(&input, f.as_ref());
        if PANICS.load(Ordering::SeqCst) > before {
            found += 1;
            let _ = std::fs::write(&findings, &input);
            let msg = LAST_PANIC.lock().map(|s| s.clone()).unwrap_or_default();
            eprintln!("fuzz {target}: iteration {n}: PANIC: {msg}");
            let keep = std::env::temp_dir().join(format!("pignav-fuzz-{target}-{n}.bin"));
            let _ = std::fs::write(&keep, &input);
            eprintln!("  input kept in {}", keep.display());
            if found >= 5 {
                break;
            }
        }
    }
    println!(
        "fuzz {target}: {n} inputs in {:.0} s, {found} panicking",
        start.elapsed().as_secs_f64()
    );
    if found > 0 {
        std::process::ExitCode::from(1)
    } else {
        std::process::ExitCode::SUCCESS
    }
}
