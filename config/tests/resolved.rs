//! The resolved config the supervisor hands its stages: every shipped config, its gains written
//! as numbers, loads back to the same flight — the same gains bit for bit, nothing else changed.

use cascade_config::FlightConfig;
use std::path::Path;

fn shipped() -> Vec<std::path::PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut v: Vec<_> = [dir.clone(), dir.join("paper")]
        .iter()
        .flat_map(|d| std::fs::read_dir(d).unwrap())
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        // certificate specs (`cascade gains certify`), campaigns (`cascade campaign`, a
        // `[campaign]` table naming a flight) and fleets (`[fleet]`, naming one flight for
        // every vehicle) are not flights
        .filter(|p| !p.to_string_lossy().ends_with("-certificate.toml"))
        .filter(|p| {
            !std::fs::read_to_string(p)
                .unwrap()
                .lines()
                .any(|l| l.trim() == "[campaign]" || l.trim() == "[fleet]")
        })
        .collect();
    v.sort();
    assert!(v.len() >= 5, "{v:?}");
    v
}

#[test]
fn every_shipped_config_resolves_to_the_same_flight_with_its_gains_as_numbers() {
    for path in shipped() {
        let cfg = FlightConfig::load(&path).unwrap();
        let text = cfg.resolved_toml();
        assert!(!text.contains("synthesize"), "{}", path.display());
        let back = FlightConfig::from_toml(&text, "resolved")
            .unwrap_or_else(|e| panic!("{}: {e}\n{text}", path.display()));
        for (a, b) in [
            (cfg.gains.position.pd(), back.gains.position.pd()),
            (cfg.gains.attitude.pd(), back.gains.attitude.pd()),
        ] {
            // bit for bit: TOML keeps an f64's shortest round-trip form
            assert_eq!(a.kp, b.kp, "{}", path.display());
            assert_eq!(a.kv, b.kv, "{}", path.display());
        }
        // and nothing but the gains' form changed
        let mut same = cfg.clone();
        same.gains = back.gains.clone();
        assert_eq!(same, back, "{}", path.display());
    }
}
