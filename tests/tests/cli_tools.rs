//! The lab tools of the `tandem` binary, run as a user runs them.
use tandem_e2e::Fixture;

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn bode_on_the_papers_profiles_writes_csv_and_png() {
    let fx = Fixture::new("bode");
    let csv = fx.dir().join("bode.csv");
    let png = fx.dir().join("fig3.png");
    let o = fx.run(
        "tandem",
        &[
            "bode",
            "--csv",
            csv.to_str().unwrap(),
            "--png",
            png.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("profile,freq_hz,mag,phase_deg"));
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    for z in ["Z1", "Z2", "Z3", "Z4", "Z5", "Z6"] {
        let curve: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r[0] == z)
            .map(|r| (r[1].parse().unwrap(), r[2].parse().unwrap()))
            .collect();
        assert!(curve.len() >= 100, "{z} has {} points", curve.len());
        // Every profile has k_low = 150 Nm/rad: the low-frequency end.
        assert!(
            (curve[0].1 - 150.0).abs() < 0.5,
            "{z} at {} Hz: {}",
            curve[0].0,
            curve[0].1
        );
    }
    // Z1 is constant stiffness; Z6 a low-pass, far below k_low near Nyquist.
    let last = |z: &str| -> f64 {
        rows.iter().rfind(|r| r[0] == z).unwrap()[2]
            .parse()
            .unwrap()
    };
    assert!((last("Z1") - 150.0).abs() < 1e-6);
    assert!(last("Z6") < 15.0);
    let png_bytes = std::fs::read(&png).unwrap();
    assert_eq!(&png_bytes[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn bode_with_explicit_parameters_and_bad_ones() {
    let fx = Fixture::new("bode-args");
    let tandem = |args: &[&str]| fx.run("tandem", args);
    let o = tandem(&["bode", "--k-low", "100", "--k-high", "50", "--f-cut", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8(o.stdout).unwrap();
    assert!(out.starts_with("profile,freq_hz,mag,phase_deg\n"));
    assert!(out.lines().count() > 100);

    let o = tandem(&["bode", "--k-low", "100", "--k-high", "50", "--f-cut", "80"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("f_cut") && e.contains("80"), "{e}");

    let o = tandem(&["bode", "--profile", "Z_nope"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("unknown impedance profile `Z_nope`"));
}

fn filter(fx: &Fixture, args: &[&str], input: &str) -> std::process::Output {
    fx.output_with_input(fx.bin("tandem").arg("filter").args(args), input.as_bytes())
}

#[test]
fn filter_renders_constant_stiffness_exactly_and_names_bad_lines() {
    let fx = Fixture::new("filter");
    let mut input = String::from("t,theta_e\n");
    for k in 0..50 {
        input.push_str(&format!("{},{}\n", k as f64 * 0.01, 0.1));
    }
    let o = filter(
        &fx,
        &["--k-low", "100", "--k-high", "100", "--f-cut", "1"],
        &input,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8(o.stdout).unwrap();
    let mut lines = out.lines();
    assert_eq!(lines.next(), Some("t,theta_e,tau"));
    let taus: Vec<f64> = lines
        .map(|l| l.split(',').nth(2).unwrap().parse().unwrap())
        .collect();
    assert_eq!(taus.len(), 50);
    for t in taus {
        assert!(
            (t - 10.0).abs() < 1e-9,
            "k = 100 Nm/rad, θ_e = 0.1 rad: {t}"
        );
    }

    let o = filter(
        &fx,
        &["--k-low", "100", "--k-high", "50", "--f-cut", "1"],
        "t,theta_e\n0,0.1\n0.01,abc\n",
    );
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("line 3"), "{e}");
}

#[test]
fn gravity_prints_one_json_line_and_refuses_bad_input() {
    let fx = Fixture::new("gravity");
    let tandem = |args: &[&str]| fx.run("tandem", args);
    let o = tandem(&["gravity", "--angles", "30,0,0,0,0,0", "--stance", "left"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8(o.stdout).unwrap();
    assert_eq!(out.lines().count(), 1);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["stance"], "left");
    // The right leg swings with its hip flexed 30°: holding it needs flexion torque.
    assert!(
        v["tau_gravity_nm"]["right_hip"].as_f64().unwrap() > 1.0,
        "{out}"
    );

    let o = tandem(&["gravity", "--angles", "30,0,0", "--stance", "left"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("6 comma-separated"));
    let o = tandem(&["gravity", "--angles", "0,0,0,0,0,0", "--stance", "hopping"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("left, right, double or none"));
}

#[test]
fn a_bad_config_file_is_refused_with_the_key_and_the_fix() {
    let fx = Fixture::new("cfg");
    let path = fx.dir().join("bad.toml");
    let text = include_str!("../../deploy/config/tandem.toml").replacen(
        "max_duty_pct = 80.0",
        "max_duty_pct = 180.0",
        1,
    );
    std::fs::write(&path, text).unwrap();
    let o = fx.run(
        "tandem",
        &[
            "--config",
            path.to_str().unwrap(),
            "gravity",
            "--angles",
            "0,0,0,0,0,0",
            "--stance",
            "double",
        ],
    );
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("`safety.max_duty_pct` = 180"), "{e}");
    assert!(e.contains("at most 100"), "{e}");
    assert_eq!(e.trim_end().lines().count(), 1, "{e}");
}

/// `tandem layout` is what a C or Python plug-in checks its mirror
/// against: the tag, and for every sample each field's offset, size and
/// type, in order, as the contract lays them out.
#[test]
fn layout_prints_the_tag_and_every_field_of_every_sample() {
    let fx = Fixture::new("layout");
    let o = fx.run("tandem", &["layout"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    let first = text.lines().next().unwrap_or_default();
    assert!(
        first.starts_with(&format!(
            "tandem layout {}",
            tandem_contract::layout::layout_tag()
        )),
        "{first}"
    );
    for s in tandem_contract::layout::samples() {
        let head = format!(
            "{} ({}): size {}, align {}",
            s.name, s.type_name, s.size, s.align
        );
        let at = text
            .find(&head)
            .unwrap_or_else(|| panic!("no `{head}` in:\n{text}"));
        let rows: Vec<Vec<&str>> = text[at..]
            .lines()
            .skip(2)
            .take(s.fields.len())
            .map(|l| l.split_whitespace().collect())
            .collect();
        for (f, row) in s.fields.iter().zip(&rows) {
            assert_eq!(row[0], f.offset.to_string(), "{}.{}", s.name, f.name);
            assert_eq!(row[1], f.size.to_string(), "{}.{}", s.name, f.name);
            assert_eq!(row[2], f.name, "{}", s.name);
            assert_eq!(row[3..].join(" "), f.ty, "{}.{}", s.name, f.name);
        }
    }
    // The plug-in docs' Reference table: gain is the f64 at byte 160.
    assert!(text.contains("     160      8  gain"), "{text}");
}
