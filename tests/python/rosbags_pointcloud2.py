"""Builds a ROS 2 sensor_msgs/PointCloud2 from a KITTI .bin with the rosbags package, passes
it through ROS's own CDR serialisation and back, and prints it as the JSON body of
POST /v1/detect (application/vnd.ros.pointcloud2+json): the test then sends it over HTTP and
gRPC. The fields are float32 x, y, z, intensity padded to a 32-byte point step (as Velodyne
drivers lay them out), so offsets and steps are exercised, not just a packed copy."""

import base64
import json
import sys

import numpy as np
from rosbags.typesys import Stores, get_typestore


def main() -> None:
    path = sys.argv[1]
    scan = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    n = len(scan)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    PointCloud2 = ts.types["sensor_msgs/msg/PointCloud2"]
    PointField = ts.types["sensor_msgs/msg/PointField"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    step = 32
    records = np.zeros((n, step), dtype=np.uint8)
    # x y z at 0, 4, 8; 4 bytes of padding; intensity at 16, then 12 spare bytes (ring, time)
    records[:, 0:12] = scan[:, 0:3].astype("<f4").view(np.uint8).reshape(n, 12)
    records[:, 16:20] = scan[:, 3:4].astype("<f4").view(np.uint8).reshape(n, 4)
    fields = [
        PointField(name=name, offset=offset, datatype=PointField.FLOAT32, count=1)
        for name, offset in [("x", 0), ("y", 4), ("z", 8), ("intensity", 16)]
    ]
    msg = PointCloud2(
        header=Header(stamp=Time(sec=0, nanosec=0), frame_id="velodyne"),
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=step,
        row_step=step * n,
        data=records.reshape(-1),
        is_dense=True,
    )
    raw = ts.serialize_cdr(msg, msg.__msgtype__)
    back = ts.deserialize_cdr(raw, "sensor_msgs/msg/PointCloud2")
    body = {
        "cloud": {
            "height": int(back.height),
            "width": int(back.width),
            "fields": [
                {"name": f.name, "offset": int(f.offset), "datatype": int(f.datatype), "count": int(f.count)}
                for f in back.fields
            ],
            "is_bigendian": bool(back.is_bigendian),
            "point_step": int(back.point_step),
            "row_step": int(back.row_step),
            "data": base64.b64encode(np.asarray(back.data, dtype=np.uint8).tobytes()).decode(),
            "is_dense": bool(back.is_dense),
        }
    }
    json.dump(body, sys.stdout)


if __name__ == "__main__":
    main()
