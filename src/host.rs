//! The machine a run or a bench ran on, as one line for its log or its table.
//!
//! Why: a measurement is only worth what is known of the machine that took it, and shared
//! servers and clusters move jobs between processors of one name (an "AMD EPYC" may be any of
//! several generations, with or without AVX-512). The line gives the processor's model name
//! with its family and model numbers (x86 CPUID, read from `/proc/cpuinfo` on Linux), the
//! threads the process may use, and the instruction-set level the kernels run at.

/// What the processor reports of itself: its model name and, on x86, its family and model.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Cpu {
    /// The model name (`model name` in `/proc/cpuinfo`), if known.
    pub model_name: Option<String>,
    /// The x86 family and model numbers (`cpu family`, `model`), if known.
    pub family_model: Option<(u32, u32)>,
}

impl Cpu {
    /// This machine's processor (empty where `/proc/cpuinfo` cannot be read).
    pub fn this() -> Self {
        std::fs::read_to_string("/proc/cpuinfo")
            .map(|s| Self::parse(&s))
            .unwrap_or_default()
    }

    /// The first processor's entries of a `/proc/cpuinfo` text.
    pub fn parse(cpuinfo: &str) -> Self {
        let mut cpu = Self::default();
        let (mut family, mut model) = (None, None);
        for line in cpuinfo.lines() {
            if line.trim().is_empty() && cpu.model_name.is_some() {
                break;
            }
            let Some((key, value)) = line.split_once(':') else {
                continue;
            };
            let value = value.trim();
            match key.trim() {
                "model name" => cpu.model_name = Some(value.to_string()),
                "cpu family" => family = value.parse().ok(),
                "model" => model = value.parse().ok(),
                _ => {}
            }
        }
        cpu.family_model = family.zip(model);
        cpu
    }
}

/// One line: processor, threads available to the process and the kernels' instruction-set
/// level, e.g. `AMD EPYC (family 26, model 2), 2 threads available, kernels at Avx512`. Read
/// once per process.
pub fn describe() -> &'static str {
    static LINE: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    LINE.get_or_init(|| {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        line(&Cpu::this(), threads, crate::simd::detected_level())
    })
}

fn line(cpu: &Cpu, threads: usize, level: crate::simd::Level) -> String {
    let name = cpu.model_name.as_deref().unwrap_or("unknown processor");
    let fm = cpu
        .family_model
        .map_or(String::new(), |(f, m)| format!(" (family {f}, model {m})"));
    format!(
        "{name}{fm}, {threads} thread{} available, kernels at {level:?}",
        if threads == 1 { "" } else { "s" }
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simd::Level;

    #[test]
    fn the_first_processor_of_a_cpuinfo_is_read() {
        let text = "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\n\
                    model name\t: AMD EPYC\nflags\t\t: fpu avx2 avx512f\n\nprocessor\t: 1\n\
                    cpu family\t: 25\nmodel\t\t: 1\nmodel name\t: Other\n";
        let cpu = Cpu::parse(text);
        assert_eq!(cpu.model_name.as_deref(), Some("AMD EPYC"));
        assert_eq!(cpu.family_model, Some((26, 2)));
        assert_eq!(
            line(&cpu, 2, Level::Avx512),
            "AMD EPYC (family 26, model 2), 2 threads available, kernels at Avx512"
        );
    }

    #[test]
    fn a_machine_without_cpuinfo_still_gets_a_line() {
        let cpu = Cpu::parse("");
        assert_eq!(cpu, Cpu::default());
        assert_eq!(
            line(&cpu, 1, Level::Baseline),
            "unknown processor, 1 thread available, kernels at Baseline"
        );
    }
}
