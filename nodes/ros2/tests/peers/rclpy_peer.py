"""A real ROS 2 node (rclpy with Fast DDS, from the ros-rclpy wheels) looking at a cardiotwin
session: the ROS graph (nodes, topics and their types, parameter services), then a parameter
set through rcl_interfaces/srv/SetParameters the way `ros2 param set` does it: one value the
node accepts, one it refuses.

usage: rclpy_peer.py NODES NODE PARAM GOOD BAD TIMEOUT_S
       rclpy_peer.py --get NODE PARAM TIMEOUT_S    (only reads the parameter back)
NODES: comma-separated cardiotwin nodes to wait for in the graph. Prints one JSON line. Run with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and ROS_DOMAIN_ID set.
"""
import json
import sys
import time

import rclpy
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters


def double(name, v):
    return Parameter(
        name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v)
    )


def call(node, client, request, timeout_s):
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout_s)
    return future.result()


def main(wanted, target, param, good, bad, timeout_s):
    rclpy.init()
    node = rclpy.create_node("cardiotwin_test_peer")
    deadline = time.time() + timeout_s
    out = {"nodes": [], "topics": {}, "services": []}
    want = {(n, "/cardiotwin") for n in wanted.split(",") + [target]}
    while time.time() < deadline:
        rclpy.spin_once(node, timeout_sec=0.2)
        nodes = set(node.get_node_names_and_namespaces())
        topics = dict(node.get_topic_names_and_types())
        if want <= nodes and "/cardiotwin/ecg" in topics:
            break
    out["nodes"] = sorted(f"{ns}/{n}" for n, ns in node.get_node_names_and_namespaces())
    out["topics"] = {
        k: v for k, v in node.get_topic_names_and_types() if k.startswith("/cardiotwin")
    }
    out["services"] = sorted(
        k for k, _ in node.get_service_names_and_types() if k.startswith(f"/cardiotwin/{target}/")
    )
    setter = node.create_client(SetParameters, f"/cardiotwin/{target}/set_parameters")
    getter = node.create_client(GetParameters, f"/cardiotwin/{target}/get_parameters")
    out["service_ready"] = setter.wait_for_service(timeout_sec=max(1.0, deadline - time.time()))
    if out["service_ready"]:
        for label, value in (("good", good), ("bad", bad)):
            res = call(node, setter, SetParameters.Request(parameters=[double(param, value)]), 20)
            out[label] = (
                {"successful": res.results[0].successful, "reason": res.results[0].reason}
                if res else None
            )
        getter.wait_for_service(timeout_sec=5)
        res = call(node, getter, GetParameters.Request(names=[param]), 10)
        out["value_after"] = res.values[0].double_value if res and res.values else None
    print(json.dumps(out), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def get_only(target, param, timeout_s):
    rclpy.init()
    node = rclpy.create_node("cardiotwin_test_reader")
    getter = node.create_client(GetParameters, f"/cardiotwin/{target}/get_parameters")
    out = {"service_ready": getter.wait_for_service(timeout_sec=timeout_s)}
    if out["service_ready"]:
        res = call(node, getter, GetParameters.Request(names=[param]), 10)
        out["value"] = res.values[0].double_value if res and res.values else None
    print(json.dumps(out), flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    a = sys.argv
    if a[1] == "--get":
        get_only(a[2], a[3], float(a[4]))
    else:
        main(a[1], a[2], a[3], float(a[4]), float(a[5]), float(a[6]))
