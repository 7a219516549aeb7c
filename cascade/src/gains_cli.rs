//! `cascade gains certify` and `cascade gains synthesize`: Theorem 1 certificates and LMI
//! synthesis for a flight's two loops, as text, TOML fragments or JSON.

use anyhow::{Context, Result, bail};
use config::FlightConfig;
use gains::Spec;
use gains::check::{self, Verification};
use gains::design::{Certificate, Design, certify, synthesize};
use nalgebra::{Matrix3, Matrix6};
use serde_json::{Value, json};
use std::path::Path;
use vehicle::PdGains;

/// The two loops of the cascade.
pub const LOOPS: [&str; 2] = ["position", "attitude"];

fn mat6_json(x: &Matrix6<f64>) -> Value {
    json!(
        (0..6)
            .map(|i| (0..6).map(|j| x[(i, j)]).collect::<Vec<_>>())
            .collect::<Vec<_>>()
    )
}

fn mat3_rows(m: &Matrix3<f64>) -> Vec<Vec<f64>> {
    (0..3)
        .map(|i| (0..3).map(|j| m[(i, j)]).collect())
        .collect()
}

fn is_diagonal(m: &Matrix3<f64>) -> bool {
    (0..3).all(|i| (0..3).all(|j| i == j || m[(i, j)] == 0.0))
}

/// A gain matrix as TOML: three diagonal entries, or three rows.
pub fn gain_toml(m: &Matrix3<f64>) -> String {
    if is_diagonal(m) {
        format!("[{}, {}, {}]", m[(0, 0)], m[(1, 1)], m[(2, 2)])
    } else {
        let rows: Vec<String> = mat3_rows(m)
            .iter()
            .map(|r| format!("[{}, {}, {}]", r[0], r[1], r[2]))
            .collect();
        format!("[{}]", rows.join(", "))
    }
}

fn gains_json(g: &PdGains) -> Value {
    json!({ "kp": mat3_rows(&g.kp), "kv": mat3_rows(&g.kv) })
}

fn poles_json(g: &PdGains) -> Value {
    json!(
        check::poles(g)
            .iter()
            .map(|p| [p.re, p.im])
            .collect::<Vec<_>>()
    )
}

fn fmt_vec(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:.4e}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn fmt_poles(g: &PdGains) -> String {
    check::poles(g)
        .iter()
        .map(|p| {
            if p.im.abs() < 1e-12 {
                format!("{:.4}", p.re)
            } else {
                format!("{:.4}{:+.4}i", p.re, p.im)
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

fn fmt_x(x: &Matrix6<f64>) -> String {
    (0..6)
        .map(|i| {
            format!(
                "      [{}]",
                (0..6)
                    .map(|j| format!("{:9.5}", x[(i, j)]))
                    .collect::<Vec<_>>()
                    .join(" ")
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn verification_json(v: &Verification) -> Value {
    json!({ "certified": v.certified, "x_eigs": v.x_eigs, "lmi_eigs": v.lmi_eigs })
}

/// Reads a certificate file: `[position] x = [[...6 rows...]]`, `[attitude] x = ...`.
fn read_certificates(path: &Path) -> Result<Vec<(String, Matrix6<f64>)>> {
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Entry {
        x: [[f64; 6]; 6],
    }
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct File {
        position: Option<Entry>,
        attitude: Option<Entry>,
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read certificate {}", path.display()))?;
    let f: File =
        toml::from_str(&text).with_context(|| format!("certificate {}", path.display()))?;
    let mut out = Vec::new();
    for (name, e) in [("position", f.position), ("attitude", f.attitude)] {
        if let Some(e) = e {
            out.push((name.to_string(), Matrix6::from_fn(|i, j| e.x[i][j])));
        }
    }
    if out.is_empty() {
        bail!(
            "certificate {} names no loop: give [position] and/or [attitude] with x = 6x6",
            path.display()
        );
    }
    Ok(out)
}

/// `cascade gains certify`. Returns whether every loop (and every given X) certified.
pub fn certify_cmd(config: &Path, certificate: Option<&Path>, as_json: bool) -> Result<bool> {
    let cfg = FlightConfig::load_unchecked(config)?;
    let given = certificate
        .map(read_certificates)
        .transpose()?
        .unwrap_or_default();
    let mut all_ok = true;
    let mut out = serde_json::Map::new();
    for name in LOOPS {
        let g = if name == "position" {
            cfg.gains.position.pd()
        } else {
            cfg.gains.attitude.pd()
        };
        let mut entry = serde_json::Map::new();
        entry.insert("gains".into(), gains_json(&g));
        entry.insert("poles".into(), poles_json(&g));
        if !as_json {
            println!(
                "{name} loop: K_p = {}, K_v = {}",
                gain_toml(&g.kp),
                gain_toml(&g.kv)
            );
            println!("  closed-loop poles: {}", fmt_poles(&g));
        }
        match certify(&g) {
            Ok(Certificate {
                x,
                verification,
                status,
                solve_time_s,
                ..
            }) => {
                entry.insert("certificate".into(), json!({ "x": mat6_json(&x), "check": verification_json(&verification), "status": status, "solve_time_s": solve_time_s }));
                if !as_json {
                    println!(
                        "  certified by Theorem 1 (23) [{status}, {:.2} ms]: X =\n{}",
                        solve_time_s * 1e3,
                        fmt_x(&x)
                    );
                    println!("  eig(X) = [{}]  (all > 0)", fmt_vec(&verification.x_eigs));
                    println!(
                        "  eig(A X + B M + (*)) = [{}]  (all < 0)",
                        fmt_vec(&verification.lmi_eigs)
                    );
                }
            }
            Err(e) => {
                all_ok = false;
                entry.insert("error".into(), json!(e.to_string()));
                if !as_json {
                    println!("  NOT CERTIFIED: {e}");
                }
            }
        }
        for (_, x) in given.iter().filter(|(n, _)| n == name) {
            let v = check::verify(&g, x);
            all_ok &= v.certified;
            if !as_json {
                println!(
                    "  given X ({}): eig(X) = [{}], eig(LMI) = [{}] -> {}",
                    certificate.unwrap().display(),
                    fmt_vec(&v.x_eigs),
                    fmt_vec(&v.lmi_eigs),
                    if v.certified {
                        "certifies these gains"
                    } else {
                        "does NOT certify these gains"
                    }
                );
            }
            entry.insert("given".into(), verification_json(&v));
        }
        out.insert(name.into(), Value::Object(entry));
    }
    out.insert("certified".into(), json!(all_ok));
    if as_json {
        println!("{}", serde_json::to_string_pretty(&Value::Object(out))?);
    }
    Ok(all_ok)
}

fn design_json(name: &str, spec: &Spec, d: &Design) -> Value {
    json!({
        "loop": name,
        "spec": spec,
        "gains": gains_json(&d.gains),
        "x": mat6_json(&d.x),
        "input_bound": d.input_bound,
        "gamma": d.gamma,
        "check": d.report,
        "status": d.status,
        "solve_time_s": d.solve_time_s,
    })
}

/// The TOML fragment of a design, ready to paste into a config.
pub fn design_toml(name: &str, spec: &Spec, d: &Design) -> String {
    let mut s = format!(
        "# synthesized for {}\n",
        serde_json::to_string(spec).unwrap_or_default()
    );
    s += &format!(
        "# poles {}; |u| <= {:.4} for |[e; de]| <= {}",
        fmt_poles(&d.gains),
        d.input_bound,
        spec.initial_error()
    );
    if let Some(g) = d.gamma {
        s += &format!(
            "; H-inf gamma = {g:.6} (sweep {:.6})",
            d.report.hinf_norm_sweep
        );
    }
    s += &format!(
        "\n[gains.{name}]\nkp = {}\nkv = {}\n",
        gain_toml(&d.gains.kp),
        gain_toml(&d.gains.kv)
    );
    s
}

/// Replaces `[gains.<loop>]` of a config file by the designed numbers, keeping the rest.
fn write_into(config: &Path, designs: &[(String, Design)]) -> Result<()> {
    let text = std::fs::read_to_string(config)
        .with_context(|| format!("cannot read {}", config.display()))?;
    let mut doc: toml_edit::DocumentMut = text
        .parse()
        .with_context(|| format!("{} is not valid TOML", config.display()))?;
    for (name, d) in designs {
        let table = doc["gains"][name.as_str()].or_insert(toml_edit::table());
        let t = table
            .as_table_like_mut()
            .with_context(|| format!("gains.{name} is not a table"))?;
        t.remove("synthesize");
        for (key, m) in [("kp", &d.gains.kp), ("kv", &d.gains.kv)] {
            let v: toml_edit::Value = gain_toml(m).parse().expect("generated TOML array");
            t.insert(key, toml_edit::Item::Value(v));
        }
    }
    std::fs::write(config, doc.to_string())
        .with_context(|| format!("cannot write {}", config.display()))?;
    FlightConfig::load(config)
        .with_context(|| format!("the written {} does not load", config.display()))?;
    Ok(())
}

/// `cascade gains synthesize`: from `spec` for `loop_name`, or from the config's
/// `synthesize` tables when `spec` is None.
pub fn synthesize_cmd(
    spec: Option<(String, Spec)>,
    config: Option<&Path>,
    write: bool,
    as_json: bool,
) -> Result<()> {
    let jobs: Vec<(String, Spec)> = match (spec, config) {
        (Some(job), _) => vec![job],
        (None, Some(path)) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            let raw: toml::Table = toml::from_str(&text)
                .with_context(|| format!("{} is not valid TOML", path.display()))?;
            let mut jobs = Vec::new();
            for name in LOOPS {
                if let Some(s) = raw
                    .get("gains")
                    .and_then(|g| g.get(name))
                    .and_then(|l| l.get("synthesize"))
                {
                    let spec: Spec = s
                        .clone()
                        .try_into()
                        .with_context(|| format!("gains.{name}.synthesize"))?;
                    jobs.push((name.to_string(), spec));
                }
            }
            if jobs.is_empty() {
                bail!(
                    "{} has no gains.*.synthesize table and no spec flag was given (e.g. --decay-rate 2)",
                    path.display()
                );
            }
            jobs
        }
        (None, None) => bail!(
            "give specification flags (e.g. --decay-rate 2 --max-input 10) or --config with synthesize tables"
        ),
    };
    let mut designs = Vec::new();
    for (name, spec) in &jobs {
        let d = synthesize(spec).map_err(|e| anyhow::anyhow!("gains.{name}: {e}"))?;
        designs.push((name.clone(), d));
    }
    if as_json {
        let v: Vec<Value> = jobs
            .iter()
            .zip(&designs)
            .map(|((n, s), (_, d))| design_json(n, s, d))
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({ "designs": v }))?
        );
    } else {
        for ((n, s), (_, d)) in jobs.iter().zip(&designs) {
            print!("{}", design_toml(n, s, d));
        }
    }
    if write {
        let path = config.context("--write needs --config FILE")?;
        write_into(path, &designs)?;
        if !as_json {
            println!("# written into {}", path.display());
        }
    }
    Ok(())
}
