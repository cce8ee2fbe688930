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

    The limits stated here (maxItems, maxLength, maximum, ...) are the defaults of `usip serve`'s
    options, each named (`--max-points`, `--max-body-bytes`, `--max-batch`, ...; also `USIP_...`
    environment variables), and of the shipped model (min_points and max_keypoints 256);
    `GET /v1/model` reports the running server's.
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
          description: >-
            Keypoints to return, 1..=max_keypoints: the model's M, 256 for the shipped model
            (GET /v1/model limits.max_keypoints); over it 422 keypoint_count. Binary bodies only.
          schema: { type: integer, minimum: 1, maximum: 256, default: 128 }
        - name: sigma_threshold
          in: query
          description: >-
            Keep only keypoints with sigma strictly below this: a finite float32 > 0, else 422
            sigma_threshold. Binary bodies only.
          schema: { type: number, exclusiveMinimum: true, minimum: 0, maximum: 3.4028234663852886e+38 }
        - name: nms_radius
          in: query
          description: >-
            Greedy NMS radius in metres, a finite float32 >= 0 (else 422 nms_radius); 0 turns NMS
            off. Binary bodies only.
          schema: { type: number, minimum: 0, maximum: 3.4028234663852886e+38, default: 0 }
        - name: seed
          in: query
          description: Seeds the model's subsampling (an unsigned 64-bit integer); equal inputs and seeds give equal keypoints. Binary bodies only.
          schema: { type: integer, minimum: 0, maximum: 18446744073709551615, default: 0 }
        - name: layout
          in: query
          description: "Record layout: xyz (12 bytes a point) or xyzi (16 bytes, KITTI .bin). Octet-stream only (PCD and PLY name their own fields: a layout with them is 400 malformed)."
          schema: { type: string, enum: [xyz, xyzi], default: xyzi }
        - name: descriptor
          in: query
          description: A descriptor at every keypoint, on the 0.2 m voxel cloud (fpfh 33 floats, shot 352, learned 32). Binary bodies only.
          schema: { type: string, enum: [fpfh, shot, learned] }
        - name: descriptor_radius
          in: query
          description: The descriptor's support radius in metres, (0, 5] (else 422 descriptor_radius); default 1.5. Binary bodies only.
          schema: { type: number, exclusiveMinimum: true, minimum: 0, maximum: 5 }
        - name: viewpoint
          in: query
          description: >-
            The sensor's position `x,y,z` in metres in the cloud's frame (three finite numbers, else
            400 malformed naming query.viewpoint), which the surface normals turn towards; default a
            PCD body's VIEWPOINT translation, else the origin (a scan in its sensor's frame). This
            option wins over the PCD header. Binary bodies only.
          schema: { type: string, pattern: '^\s*-?[0-9.eE+-]+\s*,\s*-?[0-9.eE+-]+\s*,\s*-?[0-9.eE+-]+\s*$', example: "0,0,1.73" }
        - name: detector
          in: query
          description: >-
            Who finds the keypoints: usip (the served model, the default) or a classical baseline
            as `usip eval` runs it, with the paper's settings on the 0.2 m voxel cloud of 16384
            points (iss, harris3d, sift3d; sigma 1 / (1 + response), padded to the count with
            random points of sigma 1); the answer names it in `detector`. Under the same
            limits, admission and deadline; not with descriptor (400 malformed). Binary bodies only.
          schema: { type: string, enum: [usip, iss, harris3d, sift3d], default: usip }
        - name: model
          in: query
          description: >-
            The served model to run (GET /v1/models); absent or empty = the default model, an
            unknown name 404 unknown_model listing the served ones. Binary bodies only (a JSON
            body names it in its "model" field).
          schema: { type: string }
      requestBody:
        required: true
        description: >-
          At most --max-body-bytes (33554432 by default) bytes, else 413 body_too_large (a
          declared Content-Length over it is refused unread), received within --body-timeout-ms
          (10000 by default), else 408 body_timeout. The cloud holds min_points..=--max-points
          points (256..=200000 by default; GET /v1/model limits), else 422 empty_cloud or
          too_few_points, or 413 too_many_points; every coordinate finite (else 422 non_finite).
          Octet-stream records are whole 12-byte (xyz) or 16-byte (xyzi) records, else 400
          record_length.
        content:
          application/octet-stream:
            schema: { type: string, format: binary, maxLength: 33554432 }
          application/x-pcd:
            schema: { type: string, format: binary, maxLength: 33554432 }
          application/x-ply:
            schema: { type: string, format: binary, maxLength: 33554432 }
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
        "404": { $ref: "#/components/responses/UnknownModel" }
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
        "404": { $ref: "#/components/responses/UnknownModel" }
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
                model:
                  type: string
                  description: The served model that detects both clouds (GET /v1/models); absent or empty = the default model, an unknown name 404 unknown_model.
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
        "404": { $ref: "#/components/responses/UnknownModel" }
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
      summary: The default model (or the one named) and the server's limits
      security:
        - {}
        - bearer: []
      parameters:
        - name: name
          in: query
          description: A served model's name (GET /v1/models); absent or empty = the default model.
          schema: { type: string }
      responses:
        "200":
          description: Model identity and limits
          content:
            application/json:
              schema: { $ref: "#/components/schemas/ModelInfo" }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "404": { $ref: "#/components/responses/UnknownModel" }
  /v1/models:
    get:
      summary: Every served model, in name order, the default one flagged
      security:
        - {}
        - bearer: []
      responses:
        "200":
          description: The served models
          content:
            application/json:
              schema:
                type: object
                required: [models]
                properties:
                  models:
                    type: array
                    items:
                      allOf:
                        - { $ref: "#/components/schemas/ModelInfo" }
                        - type: object
                          required: [default, memory_bytes]
                          properties:
                            default: { type: boolean, description: Whether requests naming no model run on it }
                            memory_bytes: { type: integer, description: Bytes of its weights (its weights file) }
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
  /:
    get:
      summary: The web viewer
      description: |
        One HTML page that opens or takes a dropped .bin, .pcd or .ply scan, sends it as it is
        to POST /v1/detect and draws the cloud (orbit, pan, zoom, bird's-eye) with its keypoints
        as spheres sized and coloured by sigma, the stage timings and the model version; a
        classical detector (detector=) beside USIP; and a second scan registered onto the
        first (POST /v1/register) with its inlier matches. Its script, style and three.js are
        compiled into the binary and its Content-Security-Policy allows only this origin. Open,
        like its files: its own API calls carry the key typed into it.
      responses:
        "200":
          description: The page
          content:
            text/html:
              schema: { type: string }
  /viewer/{file}:
    get:
      summary: A file of the web viewer
      parameters:
        - name: file
          in: path
          required: true
          schema:
            type: string
            enum: [viewer.js, viewer.css, three.module.min.js, OrbitControls.js, PCDLoader.js, PLYLoader.js, three-LICENSE.txt]
      responses:
        "200":
          description: The file (three.js 0.170.0, MIT, with its licence)
          content:
            text/javascript:
              schema: { type: string }
            text/css:
              schema: { type: string }
            text/plain:
              schema: { type: string }
        "404":
          description: No such file
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Error" }
  /openapi.yaml:
    get:
      summary: This document
      responses:
        "200":
          description: This OpenAPI 3 document, as committed (openapi.yaml)
          content:
            application/yaml:
              schema: { type: object, required: [openapi, info, paths] }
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
      description: >-
        Deadline in milliseconds, a whole number from 1 (else 400 malformed); past it the server
        answers 504 and skips the work. Unset: --default-deadline-ms (30000 by default). One
        shorter than the work itself takes here is refused at once (504 deadline_too_short).
      schema: { type: integer, minimum: 1, maximum: 18446744073709551615 }
  headers:
    RetryAfter:
      description: Seconds to wait before retrying
      schema: { type: integer }
    ErrorType:
      description: The error's stable reason, as in the body's error_type
      schema: { type: string }
  responses:
    UnknownModel:
      description: The request names no served model (error_type unknown_model); the message lists the served ones
      headers:
        x-usip-error-type: { $ref: "#/components/headers/ErrorType" }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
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
      description: >-
        Body over --max-body-bytes (33554432 by default; body_too_large), a cloud over
        --max-points (200000 by default; too_many_points), or a batch over --max-batch (16 by
        default; batch_too_large)
      headers:
        x-usip-error-type: { $ref: "#/components/headers/ErrorType" }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    UnsupportedMediaType:
      description: >-
        A Content-Type the operation does not list: /v1/detect takes the five of its request
        body, /v1/detect/batch application/json, /v1/register application/json or
        multipart/form-data
      headers:
        x-usip-error-type: { $ref: "#/components/headers/ErrorType" }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    Unprocessable:
      description: >-
        Well-formed but invalid: an empty cloud, fewer points than the model needs (min_points,
        before or after the 0.2 m voxel grid), a NaN/Inf coordinate, a keypoint count 0 or over
        max_keypoints, a sigma_threshold not positive, a negative nms_radius, a descriptor_radius
        outside (0, 5], or (register) clouds the registration cannot use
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
        id: { type: string, nullable: true, description: Echoed in the response }
        cloud: { $ref: "#/components/schemas/PointCloud2" }
        options: { $ref: "#/components/schemas/DetectOptions" }
        model: { type: string, nullable: true, description: "The served model to run (GET /v1/models); absent = the default model, an unknown name 404 unknown_model" }
    PointCloud2:
      type: object
      description: |
        ROS's sensor_msgs/PointCloud2 without its header. x, y, z (FLOAT32 or FLOAT64) are
        required, intensity (or i, reflectance) optional, any other field is skipped; rows may
        be padded (row_step >= point_step * width). A cloud that is not dense may hold NaN
        points, which are skipped. At most --max-points (200000 by default) points, height x
        width, else 413 too_many_points; the counts are unsigned 32-bit.
      additionalProperties: false
      required: [height, width, fields, point_step, row_step, data]
      properties:
        height: { type: integer, minimum: 0, maximum: 4294967295 }
        width: { type: integer, minimum: 0, maximum: 4294967295 }
        fields:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [name, offset, datatype, count]
            properties:
              name: { type: string }
              offset: { type: integer, minimum: 0, maximum: 4294967295 }
              datatype:
                type: integer
                minimum: 1
                maximum: 8
                description: "ROS's codes: 1 INT8, 2 UINT8, 3 INT16, 4 UINT16, 5 INT32, 6 UINT32, 7 FLOAT32, 8 FLOAT64"
              count: { type: integer, minimum: 0, maximum: 4294967295 }
        is_bigendian: { type: boolean, default: false }
        point_step: { type: integer, minimum: 1, maximum: 4294967295 }
        row_step: { type: integer, minimum: 0, maximum: 4294967295 }
        data: { type: string, format: byte, description: The records, standard base64 }
        is_dense: { type: boolean, default: false }
    DetectOptions:
      type: object
      additionalProperties: false
      description: Each option out of its range is 422, its error_type naming it.
      properties:
        keypoint_count:
          type: integer
          minimum: 1
          maximum: 256
          default: 128
          description: "1..=max_keypoints: the model's M, 256 for the shipped model (GET /v1/model limits.max_keypoints)"
        sigma_threshold:
          type: number
          nullable: true
          exclusiveMinimum: true
          minimum: 0
          maximum: 3.4028234663852886e+38
          description: Keep only keypoints with sigma strictly below this (a finite float32 > 0); null keeps all
        nms_radius:
          type: number
          minimum: 0
          maximum: 3.4028234663852886e+38
          default: 0
          description: Greedy NMS radius in metres (a finite float32 >= 0); 0 = off
        seed: { type: integer, minimum: 0, maximum: 18446744073709551615, default: 0 }
        descriptor:
          type: string
          nullable: true
          enum: [fpfh, shot, learned, null]
          description: A descriptor at every keypoint (FPFH 33 floats, SHOT 352); null computes none
        descriptor_radius:
          type: number
          nullable: true
          exclusiveMinimum: true
          minimum: 0
          maximum: 5
          description: Support radius in metres, (0, 5]; null takes 1.5
        viewpoint:
          type: array
          nullable: true
          items: { type: number }
          minItems: 3
          maxItems: 3
          description: >-
            The sensor's position [x, y, z] in metres in the cloud's frame, which the normals
            turn towards (finite, else 422 viewpoint); null is the origin, or a PCD's VIEWPOINT
    DetectRequest:
      type: object
      additionalProperties: false
      required: [points]
      properties:
        id: { type: string, nullable: true, description: Echoed in the response }
        points: { $ref: "#/components/schemas/Points" }
        options: { $ref: "#/components/schemas/DetectOptions" }
        model: { type: string, nullable: true, description: "The served model to run (GET /v1/models); absent = the default model, an unknown name 404 unknown_model" }
    Points:
      type: array
      description: >-
        x, y, z in metres, min_points..=--max-points points (256..=200000 by default; GET
        /v1/model limits): fewer are 422 empty_cloud or too_few_points, more 413
        too_many_points. Coordinates are read as float32: one past its range is 422 non_finite.
      minItems: 256
      maxItems: 200000
      items: { $ref: "#/components/schemas/Point" }
    Point:
      type: array
      items: { type: number, minimum: -3.4028234663852886e+38, maximum: 3.4028234663852886e+38 }
      minItems: 3
      maxItems: 3
    DetectBatchRequest:
      type: object
      additionalProperties: false
      required: [requests]
      properties:
        requests:
          type: array
          description: At most --max-batch clouds (16 by default; GET /v1/model limits.max_batch), else 413 batch_too_large.
          maxItems: 16
          items: { $ref: "#/components/schemas/DetectBatchItem" }
        model: { type: string, nullable: true, description: "The served model of the whole batch (GET /v1/models); absent = the default model, an unknown name 404 unknown_model" }
    DetectBatchItem:
      type: object
      description: >-
        A DetectRequest whose values are checked item by item: a cloud or an option outside the
        ranges of DetectRequest (Points, DetectOptions) fails this item alone, as its result's
        `error` in a 200, and the other items are answered. Only a body not of this shape (not
        JSON, a wrong type, an unknown field) fails the whole request, with 400 malformed.
      additionalProperties: false
      required: [points]
      properties:
        id: { type: string, nullable: true, description: Echoed in the item's result }
        points:
          type: array
          description: x, y, z in metres (see Points for the counts and values this item needs)
          items: { type: array, items: { type: number }, minItems: 3, maxItems: 3 }
        options:
          type: object
          additionalProperties: false
          description: As DetectOptions, whose ranges this item's result checks
          properties:
            keypoint_count: { type: integer, minimum: 0, maximum: 18446744073709551615 }
            sigma_threshold: { type: number, nullable: true }
            nms_radius: { type: number }
            seed: { type: integer, minimum: 0, maximum: 18446744073709551615 }
            descriptor: { type: string, nullable: true, enum: [fpfh, shot, learned, null] }
            descriptor_radius: { type: number, nullable: true }
            viewpoint: { type: array, nullable: true, items: { type: number }, minItems: 3, maxItems: 3 }
        model: { type: string, nullable: true, description: "Absent, or the batch's own model; another name fails this item (malformed)" }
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
        detector:
          type: string
          enum: [iss, harris3d, sift3d]
          description: The classical detector that answered, when the query named one; absent for USIP
        descriptor:
          type: object
          description: Present when the options asked for a descriptor; every keypoint then has one
          required: [kind, dim, radius]
          properties:
            kind: { type: string, enum: [fpfh, shot, learned] }
            dim: { type: integer }
            radius: { type: number }
    PointsCloud:
      type: object
      additionalProperties: false
      required: [points]
      properties:
        points: { $ref: "#/components/schemas/Points" }
    RegisterOptions:
      type: object
      additionalProperties: false
      description: >-
        A detection option out of its range is 422 naming it (as DetectOptions); a registration
        option out of its range (inlier_threshold .. prior_max_rotation_deg) is 400 malformed,
        naming the field and the range. Numbers are read as float32, so one that rounds to 0
        there is 0.
      properties:
        keypoints: { type: integer, nullable: true, minimum: 1, maximum: 256, default: 256, description: "Keypoints a cloud, 1..=max_keypoints (the model's M, 256 for the shipped model)" }
        sigma_threshold: { type: number, nullable: true, exclusiveMinimum: true, minimum: 0, maximum: 3.4028234663852886e+38 }
        nms_radius: { type: number, nullable: true, minimum: 0, maximum: 3.4028234663852886e+38, default: 0 }
        seed: { type: integer, nullable: true, minimum: 0, maximum: 18446744073709551615, default: 0 }
        descriptor: { type: string, nullable: true, enum: [fpfh, shot, learned, null], description: "default: learned where the model ships one (its descriptors), else fpfh" }
        descriptor_radius: { type: number, nullable: true, exclusiveMinimum: true, minimum: 0, maximum: 5, description: "(0, 5] metres; default 1.5 (fpfh, shot); learned takes only its own 2" }
        viewpoint: { type: array, nullable: true, items: { type: number }, minItems: 3, maxItems: 3, description: "The sensor's position [x, y, z] in each cloud's frame, for the normals; default the origin" }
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
        prior_max_translation: { type: number, nullable: true, exclusiveMinimum: true, minimum: 0, maximum: 1000, description: "metres, (0, 1000]; default 5; used only with a prior, checked always" }
        prior_max_rotation_deg: { type: number, nullable: true, exclusiveMinimum: true, minimum: 0, maximum: 180, description: "degrees, (0, 180]; default 30; used only with a prior, checked always" }
    RegisterRequest:
      type: object
      additionalProperties: false
      required: [source, target]
      properties:
        id: { type: string, nullable: true, description: Echoed in the response }
        source: { $ref: "#/components/schemas/PointsCloud" }
        target: { $ref: "#/components/schemas/PointsCloud" }
        options: { $ref: "#/components/schemas/RegisterOptions" }
        model: { type: string, nullable: true, description: "The served model that detects both clouds (GET /v1/models); absent = the default model, an unknown name 404 unknown_model. A multipart body names it in its `model` part" }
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
        inlier_points:
          type: array
          description: >-
            Each of inlier_pairs as positions, (source keypoint in the source's frame, target
            keypoint), for drawing the matches; absent with no inliers
          items:
            type: array
            minItems: 2
            maxItems: 2
            items: { type: array, items: { type: number }, minItems: 3, maxItems: 3 }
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
      required: [name, version, config, sha256, limits, descriptors]
      properties:
        name: { type: string }
        version: { type: string }
        config: { type: object, description: The model configuration from its manifest }
        sha256: { type: string, description: SHA-256 of the weights, hex }
        limits: { $ref: "#/components/schemas/Limits" }
        descriptors:
          type: array
          items: { type: string, enum: [fpfh, shot, learned] }
          description: >-
            The descriptors requests may ask of this model: fpfh and shot always, learned when
            its folder ships one (else a request naming it is refused on descriptor)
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
                 keypoint_count, sigma_threshold, nms_radius, descriptor_radius, registration,
                 unknown_layout, malformed, body_too_large, body_timeout, batch_too_large,
                 unsupported_media_type, unauthenticated, overloaded, deadline_unreachable, unavailable,
                 deadline_exceeded, deadline_too_short, wrong_format, internal, not_found,
                 method_not_allowed, unknown_model]
        status: { type: integer, description: The HTTP status }
