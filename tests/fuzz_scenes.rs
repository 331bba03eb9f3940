//! The scene parser under fuzzing: thousands of mutations of the shipped scenes (values,
//! types, missing and extra fields, raw bytes, huge numbers) must each give a clear error or a
//! valid start, never a panic, a hang, or an allocation beyond the memory estimate (the
//! peak bytes in use while the scene's initial conditions are made and its first forces
//! evaluated, against `limits::estimated_bytes`).
//!
//! Its own test binary, because it counts every allocation with a global allocator.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use serde_json::Value;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};
use treesph::{Scene, Simulation};

/// The system allocator, counting the bytes in use and their peak.
struct Counting;
static IN_USE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = IN_USE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, layout: Layout) {
        unsafe { System.dealloc(p, layout) };
        IN_USE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Every shipped scene, and a copy of each with its particle count (or spacing) scaled to at
/// most a few thousand particles, so that valid mutations of those can be started here.
fn corpus() -> Vec<(String, String)> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut scenes = Vec::new();
    for path in treesph::problems::scene_files(root).unwrap() {
        let name = path.strip_prefix(root).unwrap().display().to_string();
        let text = std::fs::read_to_string(&path).unwrap();
        let mut small: Value = serde_json::from_str(&text).unwrap();
        let ic = &mut small["initial_conditions"];
        for key in ["particles", "gas_particles", "halo_particles"] {
            if let Some(n) = ic.get(key).and_then(Value::as_f64) {
                ic[key] = Value::from((n as u64).min(1500));
            }
        }
        if let Some(d) = ic.get("spacing").and_then(Value::as_f64) {
            ic["spacing"] = Value::from(d.max(0.08));
        }
        small["end_time"] = Value::from(small["end_time"].as_f64().unwrap_or(1.0).min(1e-3));
        // Output times beyond the shortened end would make every small copy invalid.
        if let Some(output) = small.get_mut("output").and_then(Value::as_object_mut) {
            output.remove("snapshot_times");
            output.remove("profile_time");
            output.remove("column_density");
        }
        scenes.push((format!("small {name}"), small.to_string()));
        scenes.push((name, text));
    }
    scenes
}

/// Every path (object keys and array indices) in a JSON document.
fn paths(value: &Value, prefix: &mut Vec<Value>, out: &mut Vec<Vec<Value>>) {
    out.push(prefix.clone());
    match value {
        Value::Object(map) => {
            for (k, v) in map {
                prefix.push(Value::from(k.clone()));
                paths(v, prefix, out);
                prefix.pop();
            }
        }
        Value::Array(items) => {
            for (i, v) in items.iter().enumerate() {
                prefix.push(Value::from(i));
                paths(v, prefix, out);
                prefix.pop();
            }
        }
        _ => {}
    }
}

fn at<'a>(root: &'a mut Value, path: &[Value]) -> &'a mut Value {
    path.iter().fold(root, |v, k| match k {
        Value::String(s) => &mut v[s.as_str()],
        Value::Number(i) => &mut v[i.as_u64().unwrap() as usize],
        _ => unreachable!(),
    })
}

/// One mutation of one scene's text, chosen by `kind`, `which` and `noise`.
fn mutate(text: &str, kind: u8, which: usize, noise: u64) -> String {
    let mut doc: Value = serde_json::from_str(text).unwrap();
    let mut all = Vec::new();
    paths(&doc, &mut Vec::new(), &mut all);
    let path = &all[which % all.len()];
    let huge = [1e308, -1e308, 1.8e19, -1.0, 0.0, 1e-320, 4.2e9, 1e12];
    let replacement = match kind % 10 {
        0 => Value::from(huge[(noise % huge.len() as u64) as usize]),
        1 => Value::from(noise as i64 % 2001 - 1000),
        2 => Value::from(format!("text{}", noise % 7)),
        3 => {
            [Value::Null, Value::Bool(true), Value::Array(vec![]), serde_json::json!({})][(noise % 4) as usize].clone()
        }
        4 => {
            // Remove the field (or array element) at the path.
            if let Some((last, parent)) = path.split_last() {
                let parent = at(&mut doc, parent);
                match (parent, last) {
                    (Value::Object(map), Value::String(k)) => {
                        map.remove(k);
                    }
                    (Value::Array(items), Value::Number(i)) => {
                        let i = i.as_u64().unwrap() as usize;
                        if i < items.len() {
                            items.remove(i);
                        }
                    }
                    _ => {}
                }
            }
            return doc.to_string();
        }
        5 => {
            // An extra, unknown field next to the path's value.
            let parent = match path.split_last() {
                Some((_, parent)) => at(&mut doc, parent),
                None => &mut doc,
            };
            if let Value::Object(map) = parent {
                map.insert(format!("extra_{}", noise % 5), Value::from(1));
            }
            return doc.to_string();
        }
        6 => {
            // A number scaled by a factor from 1e-12 to 1e12, or negated.
            let v = at(&mut doc, path);
            match v.as_f64() {
                Some(x) => Value::from(
                    x * 10f64.powi((noise % 25) as i32 - 12) * if noise.is_multiple_of(2) { 1.0 } else { -1.0 },
                ),
                None => v.clone(),
            }
        }
        7 => {
            // Raw bytes: overwrite, insert or truncate, which may break the JSON or the UTF-8.
            let mut bytes = text.as_bytes().to_vec();
            let i = (noise as usize) % bytes.len().max(1);
            match (noise >> 8) % 3 {
                0 => bytes[i] = (noise >> 16) as u8,
                1 => bytes.insert(i, (noise >> 16) as u8),
                _ => bytes.truncate(i),
            }
            return String::from_utf8_lossy(&bytes).into_owned();
        }
        8 => serde_json::json!([[[[[[noise]]]]]]),
        _ => Value::from("NaN"),
    };
    *at(&mut doc, path) = replacement;
    doc.to_string()
}

/// Particles above which a valid mutation is not started here (its estimate is still made).
const START_LIMIT: f64 = 4000.0;

/// What one attempt came to.
enum Outcome {
    /// Refused with this message.
    Refused(String),
    Started {
        peak_bytes: usize,
        estimate: f64,
    },
    TooLargeToStart,
    /// An error that names nothing.
    Unclear(String),
}

/// A clear error names what is wrong: a scene error its field (or the line and column of the
/// JSON), any other error a non-empty message.
fn clear(e: &treesph::Error) -> bool {
    let message = e.to_string();
    match e {
        treesph::Error::SceneParse { message: m, .. } => m.contains("line") || m.contains("field"),
        treesph::Error::SceneField { field, .. } => !field.is_empty(),
        _ => !message.trim().is_empty(),
    }
}

fn refuse(e: treesph::Error) -> Outcome {
    if clear(&e) {
        Outcome::Refused(e.to_string())
    } else {
        Outcome::Unclear(format!("{e:?}"))
    }
}

fn attempt(text: String) -> Outcome {
    let scene = match Scene::from_json(&text, "fuzz.json") {
        Ok(scene) => scene,
        Err(e) => return refuse(e),
    };
    if let Err(e) = scene.validate() {
        return refuse(e);
    }
    let (gas, other) = match treesph::limits::estimated_particles(&scene) {
        Ok(counts) => counts,
        Err(e) => return refuse(e),
    };
    let estimate = match treesph::limits::estimated_bytes(&scene) {
        Ok(bytes) => bytes,
        Err(e) => return refuse(e),
    };
    if let Err(e) = treesph::limits::check_memory(&scene) {
        return refuse(e);
    }
    if gas + other > START_LIMIT {
        return Outcome::TooLargeToStart;
    }
    let before = IN_USE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let started = Simulation::from_scene(scene).and_then(|mut sim| sim.start());
    let peak_bytes = PEAK.load(Ordering::Relaxed).saturating_sub(before);
    match started {
        Ok(()) => Outcome::Started { peak_bytes, estimate },
        Err(e) => refuse(e),
    }
}

#[test]
fn mutated_scenes_give_a_clear_error_or_a_valid_start() {
    let corpus = corpus();
    let cases = std::env::var("TREESPH_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(3000);
    let config = Config { cases, failure_persistence: None, ..Config::default() };
    // A fixed seed: CI sees the same mutations every run.
    let rng = TestRng::from_seed(RngAlgorithm::ChaCha, &[7; 32]);
    let mut runner = TestRunner::new_with_rng(config, rng);
    let strategy = (0..corpus.len(), any::<u8>(), any::<usize>(), any::<u64>());
    let counts = std::sync::Mutex::new([0usize; 3]);
    let longest = std::sync::Mutex::new((Duration::ZERO, String::new()));
    let worst_ratio = std::sync::Mutex::new(0.0f64);
    let samples = std::sync::Mutex::new(Vec::<String>::new());
    let worst_excess = std::sync::Mutex::new(f64::NEG_INFINITY);
    let result = runner.run(&strategy, |(scene, kind, which, noise)| {
        let (name, text) = &corpus[scene];
        let mutated = mutate(text, kind, which, noise);
        let start = Instant::now();
        // Each attempt runs on its own thread and must finish within 60 s (a hang fails the
        // test instead of stalling CI; the longest measured is printed below).
        let (tx, rx) = std::sync::mpsc::channel();
        let input = mutated.clone();
        std::thread::spawn(move || {
            let outcome = std::panic::catch_unwind(|| attempt(input));
            let _ = tx.send(outcome);
        });
        let outcome = rx
            .recv_timeout(Duration::from_secs(60))
            .map_err(|_| TestCaseError::fail(format!("{name}: attempt did not finish in 60 s: {mutated}")))?
            .map_err(|_| TestCaseError::fail(format!("{name}: panicked on {mutated}")))?;
        let elapsed = start.elapsed();
        {
            let mut l = longest.lock().unwrap();
            if elapsed > l.0 {
                *l = (elapsed, name.clone());
            }
        }
        let mut c = counts.lock().unwrap();
        match outcome {
            Outcome::Refused(message) => {
                c[0] += 1;
                let mut s = samples.lock().unwrap();
                if c[0] % 500 == 1 {
                    s.push(format!("{name}: {message}"));
                }
            }
            Outcome::Unclear(error) => {
                prop_assert!(false, "{name}: an error that names nothing ({error}) for {mutated}");
            }
            Outcome::TooLargeToStart => c[2] += 1,
            Outcome::Started { peak_bytes, estimate } => {
                c[1] += 1;
                // The estimate (per-particle bytes plus the fixed costs) must bound the peak.
                let ratio = peak_bytes as f64 / estimate;
                let mut w = worst_ratio.lock().unwrap();
                *w = w.max(peak_bytes as f64 / estimate.max(1.0));
                let mut x = worst_excess.lock().unwrap();
                *x = x.max(peak_bytes as f64 - estimate);
                prop_assert!(
                    ratio <= 1.0,
                    "{name}: a start allocated {peak_bytes} bytes against an estimate of {estimate}: {mutated}"
                );
            }
        }
        Ok(())
    });
    let [refused, started, large] = *counts.lock().unwrap();
    let (time, which) = longest.lock().unwrap().clone();
    eprintln!(
        "{cases} mutations of {} scenes: {refused} refused with an error, {started} started, {large} valid but above \
         {START_LIMIT} particles (estimate checked, not started); longest attempt {:.2} s ({which}); peak allocation \
         of a start at most {:.2}x its estimate",
        corpus.len() / 2,
        time.as_secs_f64(),
        *worst_ratio.lock().unwrap()
    );
    eprintln!(
        "largest excess of a start's peak over its estimate: {:.2} MiB",
        *worst_excess.lock().unwrap() / 1048576.0
    );
    for sample in samples.lock().unwrap().iter() {
        eprintln!("  e.g. {sample}");
    }
    result.unwrap();
    assert!(started > 0 && refused > 0, "the fuzzing must exercise both outcomes");
}
