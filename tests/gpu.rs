//! The GPU path end to end (`--features wgpu`; CI runs it on lavapipe, a software Vulkan
//! device: `scripts/gpu-test.sh`): a 2-epoch run with `train.device = "gpu"` trains, checkpoints,
//! resumes and evaluates at 1024 agents, for both gradient engines; without a usable device the
//! run is refused in one line and nothing is written.
#![cfg(feature = "wgpu")]

mod common;

use common::{scratch, srsv, stderr, stdout};

const GPU_RUN: &str = r#"
[env]
name = "dubins"
agents = 3
max_steps = 12

[model]
n_embd = 16

[ppo]
epochs = 2
minibatches = 2

[train]
epochs = 2
envs = 2
steps = 8
eval_every = 1
device = "gpu"

[eval]
episodes = 1
"#;

#[test]
fn a_gpu_run_trains_checkpoints_resumes_and_evaluates_at_1024_agents() {
    for engine in ["autodiff", "fused"] {
        let d = scratch(&format!("gpu_{engine}"));
        let cfg = d.join("gpu.toml");
        std::fs::write(&cfg, GPU_RUN.replace("minibatches = 2", &format!("minibatches = 2\nengine = \"{engine}\"")))
            .unwrap();
        let runs = d.join("runs");
        let o = srsv(&["train", "--config", cfg.to_str().unwrap(), "--runs", runs.to_str().unwrap()]);
        assert!(o.status.success(), "{engine}: {}", stderr(&o));
        let run = std::fs::read_dir(&runs).unwrap().next().unwrap().unwrap().path();
        assert!(run.join("checkpoints/latest/model.bpk").is_file());
        let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=3"]);
        assert!(o.status.success(), "{engine} resume: {}", stderr(&o));
        let rows = std::fs::read_to_string(run.join("metrics.csv")).unwrap().lines().count();
        assert_eq!(rows, 4, "{engine}: header + 3 epochs");
        let o = srsv(&[
            "eval",
            "--checkpoint",
            run.to_str().unwrap(),
            "--agents",
            "8,1024",
            "--episodes",
            "1",
            "--set",
            "env.max_steps=4",
            "--json",
        ]);
        assert!(o.status.success(), "{engine} eval: {}", stderr(&o));
        let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
        assert_eq!(v["populations"][1]["agents"], 1024);
    }
}

/// With the Vulkan driver hidden the build has no device to run on: one line, exit 2, no folder.
#[test]
fn no_gpu_device_is_refused_in_one_line_and_writes_nothing() {
    let d = scratch("gpu_none");
    let cfg = d.join("gpu.toml");
    std::fs::write(&cfg, GPU_RUN).unwrap();
    let runs = d.join("runs");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_srsv"))
        .args(["train", "--config", cfg.to_str().unwrap(), "--runs", runs.to_str().unwrap()])
        // No Vulkan driver, and no EGL vendor for wgpu's OpenGL fallback.
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .env("__EGL_VENDOR_LIBRARY_FILENAMES", "/nonexistent/egl.json")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("train.device = \"gpu\""), "{err}");
    assert!(!runs.exists(), "nothing written");
}
