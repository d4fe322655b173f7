//! Checkpoint benchmark: its read-back check holds for every setting, and on lattice-like
//! data the filters pay in the order the settings promise (plain > byte shuffle > lattice
//! prediction in size for smooth fields; the "small" setting no larger than the "fast" one).
//! `lbdem bench checkpoint` runs the full-size measurement.

use lbdem::bench::checkpoint::{self as bench, BenchArray, BenchSetting, SETTINGS};
use lbdem::testing::fluid;

#[test]
fn filters_pay_in_order_on_a_small_lattice() {
    let dir = tempfile::tempdir().unwrap();
    let n = [24, 16, 12];
    let plain = BenchSetting {
        name: "plain",
        zstd_level: 1,
        filters: false,
        lattice: false,
    };
    for (label, f64s) in [
        ("at rest", fluid::fluid_at_rest(n, 1)),
        ("in motion", fluid::fluid_in_motion(n, 2)),
    ] {
        let f32s = fluid::to_f32(&f64s);
        let arrays = [("f", BenchArray::F32Lattice(&f32s, n))];
        let mut settings = vec![plain];
        settings.extend_from_slice(&SETTINGS);
        let r = bench::run(dir.path(), &arrays, &settings, &[1, 2], 1).unwrap();
        println!("fluid {label}:\n{}", bench::format_results(&r));
        let size = |name: &str| {
            r.iter()
                .filter(|x| x.setting.name == name)
                .map(|x| x.stored_bytes)
                .collect::<Vec<_>>()
        };
        for name in settings.iter().map(|s| s.name) {
            let s = size(name);
            // The same bytes at 1 and 2 threads.
            assert_eq!(s[0], s[1], "{label}, {name}");
        }
        let (p, sh, small, fast) = (
            size("plain")[0],
            size(SETTINGS[0].name)[0],
            size(SETTINGS[2].name)[0],
            size(SETTINGS[3].name)[0],
        );
        assert!(sh < p, "{label}: shuffle {sh} vs plain {p}");
        // The predictor needs fields that vary smoothly from cell to cell: on the synthetic
        // fluid at rest (a density perturbation drawn independently per cell) it amplifies
        // the noise and the byte shuffle alone is smaller.
        if label == "in motion" {
            assert!(small < sh, "{label}: lattice {small} vs shuffle {sh}");
        }
        assert!(small <= fast, "{label}: small {small} vs fast {fast}");
    }
}
