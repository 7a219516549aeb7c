//! PNG plots in the style of the paper's figures: position vs desired per axis, control
//! signals, angles, the tracking error on a log axis, and 2-D / 3-D paths.

use crate::sim::FlightLog;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;
use vehicle::kinematics::quaternion;

type Res = Result<(), Box<dyn std::error::Error>>;
type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

const ACTUAL: RGBColor = RGBColor(0, 90, 181);
const DESIRED: RGBColor = RGBColor(220, 50, 32);
const PALETTE: [RGBColor; 4] = [
    ACTUAL,
    DESIRED,
    RGBColor(0, 140, 60),
    RGBColor(120, 60, 160),
];

fn register_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // bundled font: no system font libraries needed
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

fn range(series: &[(&str, Vec<f64>)]) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in series
        .iter()
        .flat_map(|s| s.1.iter())
        .filter(|v| v.is_finite())
    {
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    if lo >= hi || lo.is_nan() || hi.is_nan() {
        let c = if lo.is_finite() { lo } else { 0.0 };
        return (c - 1.0, c + 1.0);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// One panel of time series sharing the time axis `t`.
fn panel(area: &Area, title: &str, t: &[f64], series: &[(&str, Vec<f64>)]) -> Res {
    let (lo, hi) = range(series);
    let t1 = *t.last().unwrap_or(&1.0);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t1, lo..hi)?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    for (i, (name, v)) in series.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        let style = if i == 1 && series.len() == 2 {
            c.stroke_width(1)
        } else {
            c.stroke_width(2)
        };
        chart
            .draw_series(LineSeries::new(
                t.iter().copied().zip(v.iter().copied()),
                style,
            ))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// Most points drawn per series: finer than the pixels, and lines stay smooth.
const MAX_POINTS: usize = 4000;

fn column(log: &FlightLog, f: impl Fn(&crate::sim::Record) -> f64) -> Vec<f64> {
    let step = log.records.len().div_ceil(MAX_POINTS).max(1);
    log.records.iter().step_by(step).map(f).collect()
}

/// One panel per axis: the actual value against the desired one, `pick(record, axis)`.
fn tracking_figure(
    path: &Path,
    t: &[f64],
    names: &[&str; 3],
    title: &dyn Fn(usize) -> String,
    log: &FlightLog,
    pick: &dyn Fn(&crate::sim::Record, usize) -> (f64, f64),
) -> Res {
    let root = BitMapBackend::new(path, (1000, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    for (i, a) in root.split_evenly((3, 1)).iter().enumerate() {
        let series = [
            (names[i], column(log, |r| pick(r, i).0)),
            ("desired", column(log, |r| pick(r, i).1)),
        ];
        panel(a, &title(i), t, &series)?;
    }
    root.present()?;
    Ok(())
}

/// Estimate − truth per axis of position and attitude (about the body axes) with the
/// estimator's ±2σ.
fn estimation_figure(path: &Path, t: &[f64], log: &FlightLog) -> Res {
    let root = BitMapBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let parts = root.split_evenly((3, 2));
    for i in 0..3 {
        let two_sigma =
            |r: &crate::sim::Record, j: usize| 2.0 * r.estimate.variance[j].max(0.0).sqrt();
        let p = [
            (
                "error",
                column(log, |r| r.estimate.position[i] - r.plant.position[i]),
            ),
            ("+2 sigma", column(log, |r| two_sigma(r, i))),
            ("-2 sigma", column(log, |r| -two_sigma(r, i))),
        ];
        panel(
            &parts[2 * i],
            &format!("estimate - truth: {} [m]", ["x", "y", "z"][i]),
            t,
            &p,
        )?;
        let att = |r: &crate::sim::Record| {
            (quaternion(&r.estimate.quaternion).inverse() * quaternion(&r.plant.quaternion))
                .scaled_axis()[i]
        };
        let a = [
            ("error", column(log, |r| -att(r))),
            ("+2 sigma", column(log, |r| two_sigma(r, 6 + i))),
            ("-2 sigma", column(log, |r| -two_sigma(r, 6 + i))),
        ];
        panel(
            &parts[2 * i + 1],
            &format!("attitude error about body {} [rad]", ["x", "y", "z"][i]),
            t,
            &a,
        )?;
    }
    root.present()?;
    Ok(())
}

/// Writes all plots of `log` into `dir`.
pub fn write_all(log: &FlightLog, dir: &Path, case: &str) -> Res {
    register_fonts();
    let t = column(log, |r| r.plant.header.t);
    let axes = ["x", "y", "z"];
    let angles = ["psi", "theta", "phi"];

    tracking_figure(
        &dir.join("position.png"),
        &t,
        &axes,
        &|i| format!("{case}: {} vs {}_d [m]", axes[i], axes[i]),
        log,
        &|r, i| (r.plant.position[i], r.setpoint.position_d[i]),
    )?;
    tracking_figure(
        &dir.join("angles.png"),
        &t,
        &angles,
        &|i| format!("{} vs {}_d [rad]", angles[i], angles[i]),
        log,
        &|r, i| (r.plant.euler[i], r.setpoint.xi_d[i]),
    )?;

    estimation_figure(&dir.join("estimation.png"), &t, log)?;

    let path = dir.join("controls.png");
    let root = BitMapBackend::new(&path, (1000, 1100)).into_drawing_area();
    root.fill(&WHITE)?;
    let parts = root.split_evenly((4, 1));
    let lateral = log
        .records
        .iter()
        .any(|r| r.command.force_body[0] != 0.0 || r.command.force_body[1] != 0.0);
    if lateral {
        let u: Vec<(&str, Vec<f64>)> = ["u_x", "u_y", "u_z"]
            .iter()
            .enumerate()
            .map(|(i, n)| (*n, column(log, |r| r.command.force_body[i])))
            .collect();
        panel(&parts[0], "body force U [N]", &t, &u)?;
    } else {
        panel(
            &parts[0],
            "thrust u [N]",
            &t,
            &[("u", column(log, |r| r.setpoint.thrust))],
        )?;
    }
    for i in 0..3 {
        let title = format!("tau~_{} [rad/s^2]", angles[i]);
        panel(
            &parts[i + 1],
            &title,
            &t,
            &[(angles[i], column(log, |r| r.command.tau_tilde[i]))],
        )?;
    }
    root.present()?;

    // tracking error on a log axis
    let path = dir.join("error.png");
    let root = BitMapBackend::new(&path, (1000, 450)).into_drawing_area();
    root.fill(&WHITE)?;
    // against the truth: the controller's own error field is relative to the estimate
    let e: Vec<f64> = column(log, |r| {
        (nalgebra::Vector3::from(r.setpoint.position_d) - nalgebra::Vector3::from(r.plant.position))
            .norm()
            .max(1e-14)
    });
    let (emin, emax) = e
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(*v), b.max(*v)));
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{case}: position error |e| [m]"),
            ("sans-serif", 18),
        )
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(70)
        .build_cartesian_2d(
            0.0..*t.last().unwrap_or(&1.0),
            (emin * 0.5..emax * 2.0).log_scale(),
        )?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        // plotters' default label of a log axis prints 1e-5 as 9.99…e-6
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .draw()?;
    chart.draw_series(LineSeries::new(
        t.iter().copied().zip(e.iter().copied()),
        ACTUAL.stroke_width(2),
    ))?;
    root.present()?;

    // 2-D path
    let path = dir.join("path2d.png");
    let root = BitMapBackend::new(&path, (800, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let xs = [
        column(log, |r| r.plant.position[0]),
        column(log, |r| r.setpoint.position_d[0]),
    ];
    let ys = [
        column(log, |r| r.plant.position[1]),
        column(log, |r| r.setpoint.position_d[1]),
    ];
    let (x0, x1) = range(&[("", xs[0].clone()), ("", xs[1].clone())]);
    let (y0, y1) = range(&[("", ys[0].clone()), ("", ys[1].clone())]);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{case}: path in the x-y plane [m]"),
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("x [m]")
        .y_desc("y [m]")
        .draw()?;
    for (k, name) in ["actual", "desired"].iter().enumerate() {
        let c = PALETTE[k];
        chart
            .draw_series(LineSeries::new(
                xs[k].iter().copied().zip(ys[k].iter().copied()),
                c.stroke_width(2),
            ))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;

    // 3-D path
    let path = dir.join("path3d.png");
    let root = BitMapBackend::new(&path, (900, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let zs = [
        column(log, |r| r.plant.position[2]),
        column(log, |r| r.setpoint.position_d[2]),
    ];
    let (z0, z1) = range(&[("", zs[0].clone()), ("", zs[1].clone())]);
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{case}: 3-D path [m]"), ("sans-serif", 18))
        .margin(10)
        .build_cartesian_3d(x0..x1, z0..z1, y0..y1)?;
    chart.with_projection(|mut p| {
        p.yaw = 0.6;
        p.pitch = 0.35;
        p.scale = 0.85;
        p.into_matrix()
    });
    chart.configure_axes().draw()?;
    for k in 0..2 {
        let pts = (0..xs[k].len()).map(|i| (xs[k][i], zs[k][i], ys[k][i]));
        chart.draw_series(LineSeries::new(pts, PALETTE[k].stroke_width(2)))?;
    }
    root.present()?;
    Ok(())
}

/// The campaign's plots in `dir`: campaign_rms_cdf.png (the distribution of the RMS error
/// per controller, log axis; runs that lost control never count as below) and
/// campaign_vs_uncertainty.png (the RMS error of every run against each drawn uncertainty, per
/// controller; a run that lost control is drawn as a cross at the top).
pub fn campaign(r: &crate::campaign::Report, dir: &Path) -> Res {
    register_fonts();
    // one colour per controller (a campaign compares up to eight)
    const COLOURS: [RGBColor; 8] = [
        ACTUAL,
        DESIRED,
        RGBColor(0, 140, 60),
        RGBColor(120, 60, 160),
        RGBColor(230, 150, 0),
        RGBColor(0, 170, 190),
        RGBColor(120, 120, 120),
        RGBColor(200, 0, 150),
    ];
    let names: Vec<&str> = r.summary.iter().map(|c| c.controller.as_str()).collect();
    let rms = |j: usize| -> Vec<(f64, &crate::campaign::Run)> {
        r.runs
            .iter()
            .filter(|run| !run.results[j].1.lost)
            .map(|run| (run.results[j].1.rms_error_m.max(1e-9), run))
            .collect()
    };
    let lost = |j: usize| r.runs.iter().filter(move |run| run.results[j].1.lost);
    let all: Vec<f64> = (0..names.len())
        .flat_map(|j| rms(j).into_iter().map(|x| x.0))
        .collect();
    let lo = all.iter().copied().fold(f64::INFINITY, f64::min);
    let lo = if lo.is_finite() { lo } else { 1e-3 };
    // up to the largest error a run that kept control may have
    let hi = all
        .iter()
        .copied()
        .fold(0.0, f64::max)
        .max(lo * 10.0)
        .min(crate::campaign::LOST_ERROR_M);
    let (lo, hi) = (lo / 1.5, hi * 1.5);

    let path = dir.join("campaign_rms_cdf.png");
    let root = BitMapBackend::new(&path, (1000, 650)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "RMS tracking error over {} runs (lost control: never below)",
                r.runs.len()
            ),
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((lo..hi).log_scale(), 0.0..1.0)?;
    chart
        .configure_mesh()
        .x_desc("RMS |e| [m]")
        .y_desc("fraction of runs below")
        .draw()?;
    for (j, name) in names.iter().enumerate() {
        let mut v: Vec<f64> = rms(j).into_iter().map(|x| x.0).collect();
        v.sort_by(f64::total_cmp);
        let n = r.runs.len() as f64;
        let c = COLOURS[j % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                v.iter().enumerate().map(|(i, x)| (*x, (i + 1) as f64 / n)),
                c.stroke_width(2),
            ))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;

    let path = dir.join("campaign_vs_uncertainty.png");
    let root = BitMapBackend::new(&path, (1500, 1200)).into_drawing_area();
    root.fill(&WHITE)?;
    let axes = crate::campaign::Draw::default().axes().map(|a| a.0);
    for (k, area) in root.split_evenly((3, 3)).iter().enumerate() {
        let xs: Vec<f64> = r
            .runs
            .iter()
            .map(|run| run.parameters.axes()[k].1)
            .collect();
        let (xlo, xhi) = range(&[("", xs)]);
        let mut chart = ChartBuilder::on(area)
            .caption(axes[k], ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(55)
            .build_cartesian_2d(xlo..xhi, (lo..hi).log_scale())?;
        chart.configure_mesh().y_desc("RMS |e| [m]").draw()?;
        for (j, name) in names.iter().enumerate() {
            let c = COLOURS[j % COLOURS.len()];
            chart
                .draw_series(rms(j).into_iter().map(|(e, run)| {
                    Circle::new((run.parameters.axes()[k].1, e), 2, c.mix(0.6).filled())
                }))?
                .label(*name)
                .legend(move |(x, y)| Circle::new((x + 9, y), 3, c.filled()));
            chart.draw_series(
                lost(j).map(|run| Cross::new((run.parameters.axes()[k].1, hi / 1.2), 4, c)),
            )?;
        }
        if k == 0 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }
    }
    root.present()?;
    Ok(())
}

/// `cascade replay`'s figure: per stage, its headline output as recorded and as replayed.
pub fn replay(path: &Path, stages: &[(&str, crate::replay::Trace)]) -> Res {
    register_fonts();
    let root =
        BitMapBackend::new(path, (1000, 300 * stages.len().max(1) as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    for (a, (title, (t, recorded, replayed))) in root
        .split_evenly((stages.len().max(1), 1))
        .iter()
        .zip(stages)
    {
        let step = t.len().div_ceil(MAX_POINTS).max(1);
        let thin = |v: &Vec<f64>| v.iter().step_by(step).copied().collect::<Vec<f64>>();
        let series = [("recorded", thin(recorded)), ("replayed", thin(replayed))];
        panel(a, title, &thin(t), &series)?;
    }
    root.present()?;
    Ok(())
}
