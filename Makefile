# Convenience targets; each wraps a script in tools/ (which bootstraps the venv itself).
.PHONY: demo test bench build lint clean
demo:
	tools/demo
test:
	tools/test
bench:
	tools/bench
build:
	tools/bootstrap >/dev/null && . tools/env.sh && cd ros2_ws && colcon build
lint:
	tools/bootstrap >/dev/null && .venv/bin/flake8 src tests bench
clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log out
