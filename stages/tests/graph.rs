//! The whole graph in one test process: every stage process's loop (`run_stage_on`, exactly
//! what `cascade stage …` runs) on its own thread, over the shared in-memory transport — no
//! iceoryx2 service, no socket, no second process. In lock-step its log equals the in-process
//! simulator's byte for byte, as the multi-process flights of pipeline.rs do.

use protocol::StageId;
use runtime::transport::Shared;
use runtime::{Exit, ProcessOptions, StageProcess};
use stages::pipeline::{StageArgs, load_config, run_stage_on};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Flies `config` for `duration` s in lock-step with every stage on a thread; the logger's
/// output folder.
fn fly_in_threads(config: &Path, duration: f64, out: &Path) -> PathBuf {
    let cfg = load_config(config, Some(duration)).unwrap();
    let x = Shared::new();
    // one domain per flight, named for its config
    let name = out
        .file_stem()
        .map_or("flight".into(), |n| n.to_string_lossy().into_owned());
    let domain = format!(
        "graph{}{}",
        std::process::id(),
        name.replace(['.', '-'], "")
    );
    let args = StageArgs {
        config: config.to_path_buf(),
        domain: domain.clone(),
        lockstep: true,
        duration: Some(duration),
        out: Some(out.to_path_buf()),
        ..Default::default()
    };
    std::thread::scope(|s| {
        let threads: Vec<_> = StageId::PROCESSES
            .iter()
            .map(|&id| {
                let (x, cfg, args, domain) = (x.clone(), &cfg, &args, &domain);
                s.spawn(move || {
                    let mut p = StageProcess::new(id, domain, &ProcessOptions::default())
                        .unwrap_or_else(|e| panic!("{}: {e}", id.name()));
                    let exit = run_stage_on(&mut p, &x, id, cfg, args)
                        .unwrap_or_else(|e| panic!("{}: {e}", id.name()));
                    assert_eq!(exit, Exit::Done, "{} ended its work", id.name());
                    (id, p.stats)
                })
            })
            .collect();
        for t in threads {
            let (id, stats) = t.join().expect("a stage thread panicked");
            assert_eq!(stats.dropped, 0, "{}", id.name());
        }
    });
    // the supervisor's part: the flight's files from the logger's recording
    analysis::export::export(out, out).unwrap();
    out.to_path_buf()
}

/// `cascade simulate`'s log.csv of `config` for `duration` s, made in this process.
fn simulated(config: &Path, duration: f64) -> Vec<u8> {
    let cfg = load_config(config, Some(duration)).unwrap();
    let mut v = Vec::new();
    analysis::csv::write(&analysis::sim::simulate(&cfg), &mut v).unwrap();
    v
}

#[test]
fn the_whole_graph_on_threads_flies_lock_step_equal_to_the_simulator_byte_for_byte() {
    let dir = std::env::temp_dir().join(format!("cascade-graph-{}", std::process::id()));
    for (config, duration) in [
        ("configs/default.toml", 1.0),
        ("configs/paper/example1.toml", 0.5),
    ] {
        let text = std::fs::read_to_string(root().join(config))
            .unwrap()
            .replace("continuous = true", "continuous = false");
        std::fs::create_dir_all(&dir).unwrap();
        let name = Path::new(config).file_name().unwrap();
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let out = fly_in_threads(&path, duration, &dir.join(name).with_extension("out"));
        let flown = std::fs::read(out.join("log.csv")).unwrap();
        let want = simulated(&path, duration);
        assert!(
            want.len() > 1000 && flown == want,
            "{config}: the graph's log differs from simulate ({} vs {} bytes)",
            flown.len(),
            want.len()
        );
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(
            s["pipeline"]["cycles_logged"],
            s["pipeline"]["cycles_expected"]
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}
