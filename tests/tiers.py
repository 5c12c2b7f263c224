"""Which tier each test file belongs to (tests/conftest.py applies it; docs/testing.md explains the tiers)."""

from __future__ import annotations

TIERS = ("engine", "app", "subprocess", "slow")

MARKS_BY_FILE: dict[str, tuple[str, ...]] = {
    "test_access_netns.py": ("engine", "subprocess"),
    "test_bench_reliability.py": ("engine", "slow"),
    "test_bench_fuzz_tcp.py": ("engine", "subprocess", "slow"),
    "test_bench_smoke.py": ("engine", "subprocess"),
    "test_checkpoint_hostile.py": ("slow",),
    "test_collect.py": ("engine",),
    "test_engine.py": ("engine", "subprocess"),
    "test_engine_guard.py": ("engine",),
    "test_engine_operator.py": ("engine", "subprocess"),
    "test_export_safety.py": ("subprocess", "slow"),
    "test_faults.py": ("engine", "subprocess"),
    "test_guidance.py": ("engine",),
    "test_head_pose.py": ("engine",),
    "test_headset_video.py": ("engine", "app", "subprocess"),
    "test_hts.py": ("engine",),
    "test_interrupt.py": ("subprocess", "slow"),
    "test_jobs.py": ("subprocess",),
    "test_jobs_safety.py": ("subprocess",),
    "test_kill_trials.py": ("engine", "app", "subprocess", "slow"),
    "test_learning_e2e.py": ("slow",),
    "test_learning_store.py": ("subprocess",),
    "test_lint.py": ("subprocess",),
    "test_ray.py": ("slow",),
    "test_ray_cluster.py": ("slow",),
    "test_realtime.py": ("engine", "subprocess"),
    "test_safety_limits.py": ("engine",),
    "test_saves_beside.py": ("engine", "app", "subprocess"),
    "test_store_durability.py": ("subprocess",),
    "test_store_kill.py": ("subprocess",),
    "test_store_reliability.py": ("subprocess",),
    "test_scene_seeds.py": ("engine", "subprocess"),
    "test_store_replay_scene.py": ("engine",),
    "test_tcp_attackers.py": ("slow",),
    "test_telemetry_segments.py": ("engine", "subprocess"),
    "test_ui_demos.py": ("app",),
    "test_ui_guidance.py": ("app",),
    "test_ui_jobs.py": ("app", "subprocess", "slow"),
    "test_ui_panel.py": ("app",),
    "test_ui_plot.py": ("app",),
    "test_ui_results.py": ("app",),
    "test_ui_screens_snapshots.py": ("app",),
    "test_ui_snapshots.py": ("app",),
    "test_ui_teleop.py": ("app", "engine"),
    "test_ui_tmux.py": ("app", "engine", "subprocess"),
    "test_viewer.py": ("app", "slow"),
    "test_viewer_browser.py": ("engine", "subprocess", "slow"),
}
"""What each file's tests run; a test in a file not named here is tiered by its fixtures and its own marks."""

MARKS_BY_FIXTURE: dict[str, tuple[str, ...]] = {
    "snap_compare": ("app",),
    "pytester": ("subprocess",),
}
