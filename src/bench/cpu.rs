//! The CPU a measurement ran on, named as figures name it: model, family and model numbers
//! (a virtual machine's model name can be generic), logical CPUs, and the kernels it has.

/// One line such as `Intel(R) Xeon(R) Processor (family 6 model 167), 2 CPUs; kernels: ...`.
pub fn describe() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        info.lines()
            .find(|l| l.split(':').next().is_some_and(|k| k.trim() == name))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
    };
    let model = field("model name").unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let numbers = match (field("cpu family"), field("model")) {
        (Some(f), Some(m)) => format!(" (family {f} model {m})"),
        _ => String::new(),
    };
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let features = features();
    format!(
        "{model}{numbers}, {cpus} CPUs; ISA: {}; kernels {}",
        if features.is_empty() {
            "baseline".to_string()
        } else {
            features.join(" ")
        },
        crate::kernels::describe()
    )
}

/// The vector extensions the kernels dispatch on that this CPU reports.
fn features() -> Vec<&'static str> {
    #[allow(unused_mut)]
    let mut on = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        for (name, present) in [
            ("avx2", has!("avx2")),
            ("fma", has!("fma")),
            ("avx512f", has!("avx512f")),
            ("avx512bf16", has!("avx512bf16")),
            ("avx512vnni", has!("avx512vnni")),
        ] {
            if present {
                on.push(name);
            }
        }
        if crate::inference::tiles_available() {
            on.push("amx-bf16");
        }
    }
    on
}

#[cfg(test)]
mod tests {
    #[test]
    fn names_the_cpu_count_and_the_kernels() {
        let line = super::describe();
        let cpus = std::thread::available_parallelism().unwrap().get();
        assert!(line.contains(&format!("{cpus} CPUs")), "{line}");
        assert!(line.contains("kernels "), "{line}");
    }
}
