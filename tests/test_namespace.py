"""ROS 2 ships a top-level ``launch`` package: ours, ``uwmap.launch``, neither shadows it
nor is shadowed by it when ROS's site-packages come first on PYTHONPATH."""

from helpers import run_python, run_uwmap


def test_a_sourced_ros_launch_package_changes_nothing(tmp_path):
    ros = tmp_path / "ros_site_packages" / "launch"
    ros.mkdir(parents=True)
    (ros / "__init__.py").write_text("ROS_LAUNCH = True\n")
    env = {"PYTHONPATH": str(ros.parent)}
    shown = run_uwmap("mission", "show", env=env, timeout_s=60)
    assert shown.returncode == 0, shown.stderr
    assert 'name = "paper"' in shown.stdout
    probe = "import launch, uwmap.launch; print(launch.ROS_LAUNCH, uwmap.launch.__name__)"
    both = run_python("-c", probe, env=env, timeout_s=60)
    assert both.stdout.split() == ["True", "uwmap.launch"], both.stderr
