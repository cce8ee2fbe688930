openapi: 3.0.3
info:
  title: USIP keypoint detection API
  version: "1"
  description: |
    Stable interest points (USIP, Li and Lee, ICCV 2019) for 3D lidar point clouds.
    The same engine also serves gRPC (`usip.v1.KeypointDetector`, proto/usip/v1/detector.proto).

    Every error answers with an `Error` body; `error` names the field and the limit, and
    `error_type` (also in the `x-usip-error-type` header) is a stable reason.
    When an API key is configured, `/v1/*` requires `Authorization: Bearer <key>`;
    health, metrics and this document stay open.
    Every response carries `x-request-id` (the request's own, or a generated UUID).
servers:
  - url: http://localhost:8080
paths:
  /v1/detect:
    post:
      summary: Detect keypoints in one cloud
      description: |
        The cloud in the format its Content-Type names (never guessed from the bytes):
        packed little-endian float32 records (`application/octet-stream`, e.g. a KITTI Velodyne
        `.bin` as is), a PCD file (`application/x-pcd`: DATA ascii, binary or
        binary_compressed), a PLY file (`application/x-ply`: ascii, binary little- or
        big-endian), all three with options as query parameters; or JSON with the options
        inside: points (`application/json`) or a ROS sensor_msgs/PointCloud2
        (`application/vnd.ros.pointcloud2+json`). A query on a JSON body is refused, not
        ignored; a PCD or PLY file sent as octet-stream is refused (error_type wrong_format),
        naming the Content-Type to use.
      security:
        - {}
        - bearer: []
      parameters:
        - $ref: "#/components/parameters/RequestTimeout"
        - name: keypoints
          in: query
          description: Keypoints to return, 1..=max_keypoints (GET /v1/model). Octet-stream only.
          schema: { type: integer, minimum: 1, default: 128 }
        - name: sigma_threshold
          in: query
          description: Keep only keypoints with sigma strictly below this (> 0). Octet-stream only.
          schema: { type: number, exclusiveMinimum: true, minimum: 0 }
        - name: nms_radius
          in: query
          description: Greedy NMS radius in metres; 0 turns NMS off. Octet-stream only.
          schema: { type: number, minimum: 0, default: 0 }
        - name: seed
          in: query
          description: Seeds the model's subsampling; equal inputs and seeds give equal keypoints. Octet-stream only.
          schema: { type: integer, minimum: 0, default: 0 }
        - name: layout
          in: query
          description: "Record layout: xyz (12 bytes a point) or xyzi (16 bytes, KITTI .bin). Octet-stream only (PCD and PLY name their own fields)."
          schema: { type: string, enum: [xyz, xyzi], default: xyzi }
        - name: descriptor
          in: query
          description: A descriptor at every keypoint, on the 0.2 m voxel cloud (fpfh 33 floats, shot 352). Octet-stream only.
          schema: { type: string, enum: [fpfh, shot] }
        - name: descriptor_radius
          in: query
          description: The descriptor's support radius in metres, (0, 5]; default 1.5. Octet-stream only.
          schema: { type: number, exclusiveMinimum: true, minimum: 0, maximum: 5 }
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: { type: string, format: binary }
          application/x-pcd:
            schema: { type: string, format: binary }
          application/x-ply:
            schema: { type: string, format: binary }
          application/json:
            schema: { $ref: "#/components/schemas/DetectRequest" }
          application/vnd.ros.pointcloud2+json:
            schema: { $ref: "#/components/schemas/PointCloud2Request" }
      responses:
        "200":
          description: Keypoints, most stable first
          content:
            application/json:
              schema: { $ref: "#/components/schemas/DetectResponse" }
        "400": { $ref: "#/components/responses/BadRequest" }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "408": { $ref: "#/components/responses/BodyTimeout" }
        "413": { $ref: "#/components/responses/TooLarge" }
        "415": { $ref: "#/components/responses/UnsupportedMediaType" }
        "422": { $ref: "#/components/responses/Unprocessable" }
        "429": { $ref: "#/components/responses/Overloaded" }
        "500": { $ref: "#/components/responses/Internal" }
        "503": { $ref: "#/components/responses/Unavailable" }
        "504": { $ref: "#/components/responses/DeadlineExceeded" }
  /v1/detect/batch:
    post:
      summary: Detect keypoints in several clouds
      description: |
        Up to max_batch clouds. Each result carries its own response or its own error, so one
        bad cloud does not fail the rest; request-level problems (size, type, auth, overload)
        fail the whole request.
      security:
        - {}
        - bearer: []
      parameters:
        - $ref: "#/components/parameters/RequestTimeout"
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: "#/components/schemas/DetectBatchRequest" }
      responses:
        "200":
          description: One item per request, in order
          content:
            application/json:
              schema: { $ref: "#/components/schemas/DetectBatchResponse" }
        "400": { $ref: "#/components/responses/BadRequest" }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "408": { $ref: "#/components/responses/BodyTimeout" }
        "413": { $ref: "#/components/responses/TooLarge" }
        "415": { $ref: "#/components/responses/UnsupportedMediaType" }
        "429": { $ref: "#/components/responses/Overloaded" }
        "503": { $ref: "#/components/responses/Unavailable" }
        "504": { $ref: "#/components/responses/DeadlineExceeded" }
  /v1/register:
    post:
      summary: The pose of the source cloud in the target's frame
      description: |
        Both clouds are detected in one forward pass, with descriptors at the keypoints; the
        descriptors are matched, RANSAC finds the pose and point-to-plane ICP refines it on the
        0.2 m voxel clouds. `converged` says whether the pose is trusted, `reason` why.
        Idempotent: a retry gives the same answer.
      security:
        - {}
        - bearer: []
      parameters:
        - $ref: "#/components/parameters/RequestTimeout"
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: "#/components/schemas/RegisterRequest" }
          multipart/form-data:
            schema:
              type: object
              description: |
                The clouds as files (`curl -F source=@a.bin -F target=@b.bin`); a part not
                named here is refused, and so is a part given twice.
              required: [source, target]
              additionalProperties: false
              properties:
                source:
                  type: string
                  format: binary
                  description: Packed little-endian float32 records (a KITTI .bin as is).
                target:
                  type: string
                  format: binary
                  description: As `source`.
                layout:
                  type: string
                  enum: [xyzi, xyz]
                  default: xyzi
                  description: Floats a point in both clouds.
                options:
                  $ref: "#/components/schemas/RegisterOptions"
                id:
                  type: string
                  description: Echoed in the answer.
            encoding:
              source: { contentType: application/octet-stream }
              target: { contentType: application/octet-stream }
              options: { contentType: application/json }
      responses:
        "200":
          description: The pose, its inliers, fitness and information matrix, and the verdict
          content:
            application/json:
              schema: { $ref: "#/components/schemas/RegisterResponse" }
        "400": { $ref: "#/components/responses/BadRequest" }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "408": { $ref: "#/components/responses/BodyTimeout" }
        "413": { $ref: "#/components/responses/TooLarge" }
        "415": { $ref: "#/components/responses/UnsupportedMediaType" }
        "422": { $ref: "#/components/responses/Unprocessable" }
        "429": { $ref: "#/components/responses/Overloaded" }
        "500": { $ref: "#/components/responses/Internal" }
        "503": { $ref: "#/components/responses/Unavailable" }
        "504": { $ref: "#/components/responses/DeadlineExceeded" }
  /v1/model:
    get:
      summary: The served model and the server's limits
      security:
        - {}
        - bearer: []
      responses:
        "200":
          description: Model identity and limits
          content:
            application/json:
              schema: { $ref: "#/components/schemas/ModelInfo" }
        "401": { $ref: "#/components/responses/Unauthorized" }
  /health/live:
    get:
      summary: Liveness; 200 while the process runs
      responses:
        "200":
          description: Alive
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Health" }
  /health/ready:
    get:
      summary: Readiness; 200 once the model is loaded and warmed, 503 before and from SIGTERM on
      responses:
        "200":
          description: Serving
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Health" }
        "503":
          description: Starting or draining
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Health" }
  /metrics:
    get:
      summary: Prometheus metrics (text exposition format 0.0.4)
      responses:
        "200":
          description: Metrics
          content:
            text/plain:
              schema: { type: string }
  /openapi.yaml:
    get:
      summary: This document
      responses:
        "200":
          description: OpenAPI 3 document
          content:
            application/yaml:
              schema: { type: string }
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
      description: Required only when the server runs with --api-key / USIP_API_KEY.
  parameters:
    RequestTimeout:
      name: x-request-timeout-ms
      in: header
      description: Deadline in milliseconds; past it the server answers 504 and skips the work. Default --default-deadline-ms.
      schema: { type: integer, minimum: 1 }
  headers:
    RetryAfter:
      description: Seconds to wait before retrying
      schema: { type: integer }
    ErrorType:
      description: The error's stable reason, as in the body's error_type
      schema: { type: string }
  responses:
    BadRequest:
      description: "Malformed: invalid JSON, a body that is not whole records, an unknown layout, a bad query parameter or header"
      headers:
        x-usip-error-type: { $ref: "#/components/headers/ErrorType" }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    Unauthorized:
      description: Missing or wrong API key
      headers:
        WWW-Authenticate:
          schema: { type: string, enum: [Bearer] }
        x-usip-error-type: { $ref: "#/components/headers/ErrorType" }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    BodyTimeout:
      description: The body did not arrive within --body-timeout-ms
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    TooLarge:
      description: Body over --max-body-bytes, a cloud over --max-points, or a batch over --max-batch
      headers:
        x-usip-error-type: { $ref: "#/components/headers/ErrorType" }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    UnsupportedMediaType:
      description: Content-Type other than application/octet-stream or application/json (batch - JSON only)
      headers:
        x-usip-error-type: { $ref: "#/components/headers/ErrorType" }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    Unprocessable:
      description: "Well-formed but invalid: empty cloud, fewer points than the model needs, NaN/Inf coordinate, keypoint count 0 or over max_keypoints, sigma_threshold not positive, negative nms_radius"
      headers:
        x-usip-error-type: { $ref: "#/components/headers/ErrorType" }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    Overloaded:
      description: >-
        Shed at once, before the body is read: more than --max-concurrent clouds in flight
        (error_type overloaded), or the clouds already admitted ahead of this one (the queue)
        would, at the measured seconds a cloud, outlast the request's deadline (error_type
        deadline_unreachable). Retry after Retry-After, here or on another replica. A deadline
        the work itself cannot meet with nothing queued is a 504 deadline_too_short instead.
      headers:
        Retry-After: { $ref: "#/components/headers/RetryAfter" }
        x-usip-error-type: { $ref: "#/components/headers/ErrorType" }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    Internal:
      description: The model failed on this cloud
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    Unavailable:
      description: The model is still loading, or the server is shutting down
      headers:
        Retry-After: { $ref: "#/components/headers/RetryAfter" }
        x-usip-error-type: { $ref: "#/components/headers/ErrorType" }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    DeadlineExceeded:
      description: >-
        The deadline passed before the answer was ready (error_type deadline_exceeded), or, at
        once and before the body is read, the deadline is shorter than the work itself takes
        at the fastest pace this server has measured, with nothing queued (error_type
        deadline_too_short): a retry fails the same way, a longer deadline does not.
      headers:
        x-usip-error-type: { $ref: "#/components/headers/ErrorType" }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
  schemas:
    PointCloud2Request:
      type: object
      additionalProperties: false
      required: [cloud]
      properties:
        id: { type: string, description: Echoed in the response }
        cloud: { $ref: "#/components/schemas/PointCloud2" }
        options: { $ref: "#/components/schemas/DetectOptions" }
    PointCloud2:
      type: object
      description: |
        ROS's sensor_msgs/PointCloud2 without its header. x, y, z (FLOAT32 or FLOAT64) are
        required, intensity (or i, reflectance) optional, any other field is skipped; rows may
        be padded (row_step >= point_step * width). A cloud that is not dense may hold NaN
        points, which are skipped.
      additionalProperties: false
      required: [height, width, fields, point_step, row_step, data]
      properties:
        height: { type: integer, minimum: 0 }
        width: { type: integer, minimum: 0 }
        fields:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [name, offset, datatype, count]
            properties:
              name: { type: string }
              offset: { type: integer, minimum: 0 }
              datatype:
                type: integer
                minimum: 1
                maximum: 8
                description: "ROS's codes: 1 INT8, 2 UINT8, 3 INT16, 4 UINT16, 5 INT32, 6 UINT32, 7 FLOAT32, 8 FLOAT64"
              count: { type: integer, minimum: 0 }
        is_bigendian: { type: boolean, default: false }
        point_step: { type: integer, minimum: 1 }
        row_step: { type: integer, minimum: 0 }
        data: { type: string, format: byte, description: The records, standard base64 }
        is_dense: { type: boolean, default: false }
    DetectOptions:
      type: object
      additionalProperties: false
      properties:
        keypoint_count: { type: integer, minimum: 1, default: 128, description: "1..=max_keypoints" }
        sigma_threshold:
          type: number
          nullable: true
          description: Keep only keypoints with sigma strictly below this (> 0); null keeps all
        nms_radius: { type: number, minimum: 0, default: 0, description: Greedy NMS radius in metres; 0 = off }
        seed: { type: integer, minimum: 0, default: 0 }
        descriptor:
          type: string
          nullable: true
          enum: [fpfh, shot, null]
          description: A descriptor at every keypoint (FPFH 33 floats, SHOT 352); null computes none
        descriptor_radius:
          type: number
          nullable: true
          exclusiveMinimum: true
          minimum: 0
          maximum: 5
          description: Support radius in metres; null takes 1.5
    DetectRequest:
      type: object
      additionalProperties: false
      required: [points]
      properties:
        id: { type: string, description: Echoed in the response }
        points:
          type: array
          description: x, y, z in metres; at most max_points
          items:
            type: array
            items: { type: number }
            minItems: 3
            maxItems: 3
        options: { $ref: "#/components/schemas/DetectOptions" }
    DetectBatchRequest:
      type: object
      additionalProperties: false
      required: [requests]
      properties:
        requests:
          type: array
          description: At most max_batch clouds
          items: { $ref: "#/components/schemas/DetectRequest" }
    Keypoint:
      type: object
      required: [position, sigma]
      properties:
        position:
          type: array
          items: { type: number }
          minItems: 3
          maxItems: 3
        sigma: { type: number, description: Uncertainty; smaller is more stable }
        descriptor:
          type: array
          items: { type: number }
          description: Present when the options asked for a descriptor (dim floats)
    Timings:
      type: object
      description: Seconds spent in each stage
      required: [queue, preprocess, normals, sampling, grouping, network, select]
      properties:
        queue: { type: number }
        preprocess: { type: number }
        normals: { type: number }
        sampling: { type: number }
        grouping: { type: number }
        network: { type: number }
        select: { type: number }
        describe: { type: number, description: Descriptors, when asked for }
    DetectResponse:
      type: object
      required: [keypoints, proposals, timings, model_version]
      properties:
        id: { type: string }
        keypoints:
          type: array
          description: Sorted by ascending sigma
          items: { $ref: "#/components/schemas/Keypoint" }
        proposals: { type: integer, description: Candidates before the sigma threshold, NMS and the count cut }
        timings: { $ref: "#/components/schemas/Timings" }
        model_version: { type: string }
        descriptor:
          type: object
          description: Present when the options asked for a descriptor; every keypoint then has one
          required: [kind, dim, radius]
          properties:
            kind: { type: string, enum: [fpfh, shot] }
            dim: { type: integer }
            radius: { type: number }
    PointsCloud:
      type: object
      additionalProperties: false
      required: [points]
      properties:
        points:
          type: array
          description: x, y, z in metres; at most max_points
          items:
            type: array
            items: { type: number }
            minItems: 3
            maxItems: 3
    RegisterOptions:
      type: object
      additionalProperties: false
      properties:
        keypoints: { type: integer, minimum: 1, default: 256, description: "Keypoints a cloud, 1..=max_keypoints" }
        sigma_threshold: { type: number, nullable: true, exclusiveMinimum: true, minimum: 0 }
        nms_radius: { type: number, minimum: 0, default: 0 }
        seed: { type: integer, minimum: 0, default: 0 }
        descriptor: { type: string, enum: [fpfh, shot], default: fpfh }
        descriptor_radius: { type: number, nullable: true, exclusiveMinimum: true, minimum: 0, maximum: 5, description: default 1.5 }
        inlier_threshold: { type: number, nullable: true, exclusiveMinimum: true, minimum: 0, maximum: 10, description: RANSAC inlier distance in metres; default 1.0 }
        max_iterations: { type: integer, nullable: true, minimum: 1, maximum: 10000, description: "RANSAC trials at most, up to the server's --max-ransac-iterations (10000 by default)" }
        confidence: { type: number, nullable: true, exclusiveMinimum: true, minimum: 0, exclusiveMaximum: true, maximum: 1, description: default 0.99 }
        mutual: { type: boolean, default: false, description: Keep only mutual nearest-neighbour matches }
        ratio: { type: number, nullable: true, exclusiveMinimum: true, minimum: 0, maximum: 1, description: Lowe's ratio test; null = off }
        refine: { type: string, nullable: true, enum: [icp, none, null], description: default icp }
        yaw_only: { type: boolean, default: false, description: Rotation about z only (2-point samples) }
        prior:
          type: array
          nullable: true
          description: An initial guess, 4x4 row-major rigid pose (source into target); RANSAC keeps hypotheses near it
          items:
            type: array
            items: { type: number }
            minItems: 4
            maxItems: 4
          minItems: 4
          maxItems: 4
        prior_max_translation: { type: number, nullable: true, exclusiveMinimum: true, minimum: 0, maximum: 1000, description: metres; default 5 }
        prior_max_rotation_deg: { type: number, nullable: true, exclusiveMinimum: true, minimum: 0, maximum: 180, description: degrees; default 30 }
    RegisterRequest:
      type: object
      additionalProperties: false
      required: [source, target]
      properties:
        id: { type: string, description: Echoed in the response }
        source: { $ref: "#/components/schemas/PointsCloud" }
        target: { $ref: "#/components/schemas/PointsCloud" }
        options: { $ref: "#/components/schemas/RegisterOptions" }
    RegisterResponse:
      type: object
      required: [transform, inliers, inlier_pairs, correspondences, inlier_ratio, iterations, information, converged, reason, timings, source_keypoints, target_keypoints, detect_seconds, model_version]
      properties:
        id: { type: string }
        transform:
          type: array
          description: Source into target, 4x4 row-major
          items: { type: array, items: { type: number }, minItems: 4, maxItems: 4 }
        inliers: { type: integer, description: RANSAC inliers after the least-squares refit }
        inlier_pairs:
          type: array
          description: (source keypoint, target keypoint) of each inlier
          items: { type: array, items: { type: integer }, minItems: 2, maxItems: 2 }
        correspondences: { type: integer }
        inlier_ratio: { type: number }
        iterations: { type: integer }
        fitness: { type: number, nullable: true, description: After ICP, share of source voxel points with a target point within 1 m }
        rmse: { type: number, nullable: true }
        information:
          type: array
          description: 6x6 information matrix of the pose (rotation first), row-major
          items: { type: array, items: { type: number }, minItems: 6, maxItems: 6 }
        converged: { type: boolean }
        reason: { type: string, description: The thresholds and the values that decided converged }
        timings:
          type: object
          properties:
            matching: { type: number }
            ransac: { type: number }
            refine: { type: number }
        source_keypoints: { type: integer }
        target_keypoints: { type: integer }
        detect_seconds: { type: number, description: Both detections in one pass, descriptors included }
        model_version: { type: string }
    BatchItem:
      type: object
      description: Exactly one of response and error
      properties:
        id: { type: string }
        response: { $ref: "#/components/schemas/DetectResponse" }
        error: { $ref: "#/components/schemas/Error" }
    DetectBatchResponse:
      type: object
      required: [results]
      properties:
        results:
          type: array
          items: { $ref: "#/components/schemas/BatchItem" }
    Limits:
      type: object
      required: [max_points, min_points, max_keypoints, max_batch, max_batch_clouds, max_batch_points, max_body_bytes, max_concurrent, max_stream_in_flight]
      properties:
        max_points: { type: integer }
        min_points: { type: integer }
        max_keypoints: { type: integer }
        max_batch: { type: integer }
        max_batch_clouds: { type: integer }
        max_batch_points: { type: integer }
        max_body_bytes: { type: integer }
        max_concurrent: { type: integer }
        max_stream_in_flight: { type: integer }
    ModelInfo:
      type: object
      required: [name, version, config, sha256, limits]
      properties:
        name: { type: string }
        version: { type: string }
        config: { type: object, description: The model configuration from its manifest }
        sha256: { type: string, description: SHA-256 of the weights, hex }
        limits: { $ref: "#/components/schemas/Limits" }
    Health:
      type: object
      required: [status]
      properties:
        status: { type: string, enum: [alive, starting, serving, draining] }
    Error:
      type: object
      required: [error, error_type, status]
      properties:
        error: { type: string, description: Names the field and the limit }
        error_type:
          type: string
          enum: [empty_cloud, record_length, non_finite, too_few_points, too_many_points, invalid_cloud,
                 keypoint_count, sigma_threshold, nms_radius, unknown_layout, malformed, body_too_large,
                 body_timeout, batch_too_large, unsupported_media_type, unauthenticated, overloaded,
                 deadline_unreachable, unavailable, deadline_exceeded, deadline_too_short, wrong_format, internal]
        status: { type: integer, description: The HTTP status }
