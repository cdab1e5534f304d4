openapi: 3.0.3
info:
  title: mapfuse REST API
  version: "v1"
  description: |
    REST API of `mapfused`, the mapfuse map server: versioned 3D occupancy maps (OctoMap octrees)
    built from point-cloud scans, with point / ray / segment queries, 2D grid projections, OctoMap
    and PCD export, OctoMap import, a version history and binary diffs between versions.

    All routes live under `/v1/` except `/healthz`, `/readyz`, `/metrics` and the optional static viewer at `/`. The
    server reports its own version, the API version and the active limits at `GET /v1/info`.

    ## Conventions

    * **Coordinates** are metres in the map frame, `[x, y, z]` arrays of finite numbers in JSON,
      and comma-separated `x,y,z` in query parameters (plain decimal or exponent notation, e.g.
      `0.5,-1e-3,2`; no spaces, no leading `+`; `nan`/`inf` are rejected).
    * **Map ids** are positive integers. A path of the right shape whose id is not a positive
      integer (`/v1/maps/abc`, `/v1/maps/0`) answers `404 map_not_found`.
    * **Content types** are matched case-insensitively and without parameters
      (`application/json; charset=utf-8` is `application/json`). JSON routes also accept a request
      with no `Content-Type`. Any other type answers `415 unsupported_media_type` — note that
      `curl -d` sends `application/x-www-form-urlencoded`, so pass
      `-H 'Content-Type: application/json'`.
    * **JSON request bodies are strict**: the body must be a JSON object (`invalid_json`
      otherwise), unknown keys are rejected (`unknown_field`), and values are type- and
      range-checked (`invalid_field` unless a more specific code is listed).
    * **HEAD** is accepted on every GET route (same status and headers, no body).
    * A known path with a method it does not support answers `405 method_not_allowed` with an
      `Allow` header listing the methods it supports (e.g. `Allow: GET, PATCH, DELETE`). An unknown
      path answers `404 route_not_found`.
    * Query parameters a route does not use are ignored. On repeats, the last value wins.

    ## Versions and consistency

    * Every map starts at **version 0** (empty). Each request that changes the map (a scan, an
      OctoMap import) creates exactly one new version `n + 1`; writes to one map are serialised.
    * **A version is acknowledged only once it is durable**: the response is sent after the
      version's change set is committed to the SQLite store (with the default `--sync full` it
      survives power loss; with `--sync normal`, a process crash only).
    * **A rejected request changes nothing.** Every handler validates its whole input before it
      modifies the map; if the store fails, the in-memory copy is rolled back and nothing is
      published (`500 storage_error`).
    * **A write that changes nothing creates no version**: it answers `200` with the current
      version and `changed_leaves: 0`.
    * **Queries answer the version they used** — in the `version` field of JSON responses, or in
      the `X-Mapfuse-Version` header of binary and file responses. Without `version` they read the
      latest version (never waiting for writers); with `version=n` they read that past version
      (rebuilt from the nearest snapshot plus diffs, and cached). A version above the latest
      answers `404 version_not_found`.

    ## Errors

    Every error body has the same shape (schema `Error`):
    `{"error":{"code":"map_not_found","message":"map 7 not found"}}`. `code` is a stable
    machine-readable reason and part of the API contract; `message` is for humans and may change.

    | HTTP | code | when |
    |---|---|---|
    | 400 | `bad_request` | answered by the HTTP server before routing: malformed HTTP framing (the connection is then closed), a request target that is not a path, bad percent-encoding in the path or query |
    | 400 | `invalid_json` | body is not valid JSON (including invalid UTF-8), or not a JSON object |
    | 400 | `unknown_field` | a JSON object has a key the route does not accept |
    | 400 | `invalid_field` | a JSON member has the wrong type, is missing, or is out of range (e.g. `origin is required`, `rays[0].direction must not be zero`, `version must be a non-negative integer`); also `max_range_m` ≤ 0 given as a scan query parameter |
    | 400 | `invalid_name` | map `name` missing, not a string, empty, over 200 bytes, or containing control characters |
    | 400 | `invalid_resolution` | `resolution_m` missing or outside [0.001, 10] |
    | 400 | `invalid_sensor_model` | a `sensor_model` value outside its range |
    | 400 | `invalid_points` | a point is NaN or infinite (JSON, binary body, or an infinite coordinate in a PCD/PLY file) |
    | 400 | `invalid_origin` | the scan origin is not finite as float32 (e.g. `1e300`) |
    | 400 | `out_of_bounds` | a scan point or origin, a ray origin, or a segment end lies outside the volume the octree can represent (±32767 × resolution per axis, e.g. ±1638 m at 0.05 m) |
    | 400 | `invalid_binary` | an `application/octet-stream` body is not a whole number of 12-byte float32 triples |
    | 400 | `invalid_parameter` | a query parameter is malformed or out of range (`version`, `limit`, `from`, `to`, `bbox`, `state`, `z_min`, `z_max`, `format`, `origin`), a binary scan without `origin`, a diff without `to` |
    | 400 | `invalid_cloud` | PCL cannot read the PCD / PLY file (or it is empty) |
    | 400 | `invalid_octomap` | an imported file is not a well-formed OctoMap `.bt`/`.ot` of type `OcTree`; the message names what is wrong and the byte offset: header (`id OcTree`, `size`, `res` finite > 0, `data`, each once), a tree deeper than 16 levels, a NaN or infinite `.ot` value, a node count other than the header's `size`, a truncated file or trailing bytes (`.ot` values are clamped to the map's sensor-model bounds) |
    | 400 | `resolution_mismatch` | an imported OctoMap's resolution differs from the map's |
    | 400 | `invalid_diff` | reserved: raised by the diff decoder; no current route decodes client-supplied diffs |
    | 401 | `unauthorized` | auth is on (`--auth on`, or `auto` beyond loopback) and the request has no valid bearer token (missing, malformed, unknown, wrong secret or revoked); `WWW-Authenticate: Bearer realm="mapfuse"` (with `error="invalid_token"` for a bad one). Every route but `/healthz`, the stream upgrade, the event feed and static files (docs/security.md) |
    | 403 | `forbidden` | the token lacks the route's scope (`map:read` < `map:write` < `map:admin`, per map or all; `server:admin` for `/v1/tokens` and `/metrics`), e.g. a token for map 3 on map 4 |
    | 403 | `host_not_allowed` | the `Host` header names a dotted host that is not localhost, an IP literal or an `--allowed-host` (DNS-rebinding guard); also two `Host` fields |
    | 403 | `origin_not_allowed` | an unsafe method (POST/PUT/PATCH/DELETE), a WebSocket upgrade or a CORS preflight with an `Origin` that is neither the request's own (`Host`) nor an `--allowed-origin` |
    | 404 | `token_not_found` | `DELETE /v1/tokens/{id}` (or `mapfused token revoke`) of an unknown token id |
    | 400 | `invalid_scope` | `POST /v1/tokens` (or `mapfused token create`) with a scope that is not `map:read|write|admin[:<map id>]` or `server:admin` |
    | 415 | `content_type_required` | a request with a body (or a scan with none) and no `Content-Type`: a browser form or `text/plain` beacon must not pass for JSON |
    | 429 | `rate_limited` | the token made more than `--rate-limit-rps` (200) requests per second beyond a burst of `--rate-limit-burst` (400); `Retry-After` in seconds |
    | 404 | `map_not_found` | no map with this id (or the id is not a positive integer) |
    | 404 | `version_not_found` | the requested version is above the map's latest |
    | 404 | `route_not_found` | no route for this path (and, with a web root, no such static file) |
    | 405 | `method_not_allowed` | the path exists but not with this method; see the `Allow` header |
    | 409 | `version_conflict` | the store's head moved under a commit (another writer on the same database); nothing was changed |
    | 413 | `payload_too_large` | body over `max_body_bytes` (answered by the HTTP server before routing — from `Content-Length` before the body is read, or as soon as a chunked body passes the limit — and the connection is then closed; the API checks again) |
    | 413 | `too_many_points` | a scan or point query over `max_points_per_request` points; a `cloud.pcd` export that would exceed it |
    | 413 | `too_many_rays` | a ray query over `max_rays_per_request` rays |
    | 413 | `too_many_segments` | a segment query over `max_rays_per_request` segments |
    | 413 | `segment_too_long` | a segment crossing more voxels than `max_points_per_request` |
    | 413 | `grid_too_large` | the map's xy extent (width × height, counted from the voxel keys) has more cells than `max_grid_cells` (64000000) for PGM/PNG/YAML, or than `max_json_grid_cells` (`--max-json-grid-cells`, 4000000) for `format=json`; the message gives the limit |
    | 413 | `query_too_expensive` | a ray query whose rays' `max_range_m` / resolution, or a segment query whose segments' voxels crossed, sum to more than `max_ray_voxels_per_request` (200000000) |
    | 413 | `scan_too_expensive` | a scan or streamed frame whose rays (origin to each end point voxel, cut at `max_range_m`) cross more than `max_scan_ray_voxels` voxels (`--max-scan-ray-voxels`, 100000000); refused before any ray is cast, nothing changed |
    | 413 | `json_too_large` | an `application/json` body over `max_json_body_bytes` (`--max-json-body-bytes`, 16 MiB): JSON parses to ~20x its size; send points as `application/octet-stream` float32 triples (up to `--max-body-bytes`) |
    | 413 | `too_large` | the request needed more memory than the server could allocate |
    | 415 | `unsupported_media_type` | a `Content-Type` the route does not accept |
    | 431 | `headers_too_large` | answered by the HTTP server: request header over `--max-header-bytes` (default 64 KiB) |
    | 400 | `tls_required` | answered by the HTTP server: a plain-HTTP request to a server started with `--tls-cert`/`--tls-key` (use `https://`/`wss://`); the connection is then closed |
    | 503 | `too_many_connections` | answered by the HTTP server at accept, before reading a request: the client address holds `--max-connections-per-address` (64) connections, or the server `--max-connections` (1024); `Retry-After: 1`, then closed. Over TLS the connection is closed without an answer |
    | 503 | `too_many_watchers` | `GET /v1/maps/{id}/events` when the client address watches `--max-event-watchers-per-address` (16) streams, or the server `--max-event-watchers` (256); `Retry-After: 5`, the connection stays usable |
    | 503 | `shutting_down` | the server reached its `--shutdown-timeout-s` (10 s) while this request's handler still ran; the request may or may not have taken effect |
    | 422 | `map_too_large` | the change would leave the map with more leaves than `--max-map-leaves` (50000000); it was rolled back, nothing was stored |
    | 422 | `too_many_new_leaves` | a scan or streamed frame that would update more than `max_scan_updated_voxels` distinct voxels (`--max-scan-updated-voxels`, 8000000: an upper bound of the leaves it creates); refused before the map changes. A streamed frame gets it as its frame error; the batch's other frames are fused |
    | 422 | `map_too_large` | also: an imported `.bt`/`.ot` whose header declares more than `max_import_nodes` nodes (`--max-import-nodes`, 20000000); refused before any node is read |
    | 422 | `merge_too_expensive` | `PUT .../merge`: the merge's estimated cost (every step's points × their ray lengths in voxels) is over `--max-merge-voxel-visits` (500000000); refused before any work |
    | 503 | `map_unavailable` | the map failed to load at start (e.g. a corrupt stored change set) and is quarantined: only `GET /v1/maps/{id}` (with `"state":"unavailable"` and its `error`) and `DELETE` work on it; see docs/operations.md |
    | 503 | `map_loading` | the server has just started and has not restored this map yet (maps are restored in the background, by id; docs/operations.md): every route on it (queries, scans, exports, versions, diffs, sessions, events, the stream upgrade, merges, corrections, rename, and routes of another map that read it, such as `compare?reference=`) but `GET` and `DELETE /v1/maps/{id}`; `Retry-After: 1`. Asking for a map moves it to the front of the restore. Never a 404 or an empty map: the map exists and will answer shortly |
    | 503 | `shutting_down` | also: a merge running when the server got SIGTERM was cancelled; nothing was changed |
    | 507 | `insufficient_storage` | the disk holding the database is full (or the database reached `--db-max-bytes`); nothing was changed, and writes succeed again once there is space |
    | 500 | `storage_error` | the store failed; nothing was changed (`"the store failed; nothing was changed"`) |
    | 500 | `internal` | a bug; details go to the server log only |

    ## Limits (defaults, reported by `GET /v1/info`)

    | limit | default |
    |---|---|
    | `max_body_bytes` | 268435456 (256 MiB; `--max-body-bytes`) |
    | `max_points_per_request` | 20000000 |
    | `max_rays_per_request` | 1000000 (rays, and segments) |
    | `max_voxels_per_response` | 2000000 |
    | `max_grid_cells` | 64000000 (PGM, PNG, YAML grids) |
    | `max_json_grid_cells` | 4000000 (`format=json` grids; `--max-json-grid-cells`) |
    | `max_json_body_bytes` | 16777216 (any `application/json` body; `--max-json-body-bytes`; above: 413 `json_too_large`) |
    | `max_ray_voxels_per_request` | 200000000 (ray and segment queries) |
    | `max_scan_ray_voxels` | 100000000 (per scan or streamed frame; `--max-scan-ray-voxels`) |
    | `max_scan_updated_voxels` | 8000000 (per scan or streamed frame; `--max-scan-updated-voxels`) |
    | `max_import_nodes` | 20000000 (per `.bt`/`.ot` import; `--max-import-nodes`) |

    ## Static viewer

    When the server runs with a web root (`--web-root DIR`), every GET/HEAD request whose path
    does not start with `/v1/` and matches no route is served from that directory (`/` serves
    `index.html`); see the `/` and `/{file}` paths. Without a web root these answer
    `404 route_not_found`.
servers:
  - url: http://127.0.0.1:8080
    description: mapfused defaults (--host 127.0.0.1 --port 8080)
tags:
  - name: meta
    description: Health and server information.
  - name: maps
    description: Creating, listing, renaming and deleting maps.
  - name: scans
    description: Inserting point clouds (new versions).
  - name: queries
    description: Read-only queries at the latest or a given version.
  - name: exports
    description: Voxel listings, 2D grids, OctoMap and PCD files.
  - name: import
    description: Replacing a map's content from an OctoMap file.
  - name: history
    description: Version history and diffs.
  - name: streaming
    description: WebSocket sessions for robots (docs/protocol.md).
  - name: merging
    description: Initial-guess models, merge strategies and map comparison (docs/merging.md).
  - name: viewer
    description: The static web viewer (only with a web root) and what it watches (events, sessions).

paths:
  /healthz:
    get:
      tags: [meta]
      operationId: healthz
      summary: Liveness probe
      description: Always `200 {"status":"ok"}` while the server runs.
      responses:
        "200":
          description: The server is up.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Health"
              example:
                status: ok

  /readyz:
    get:
      tags: [meta]
      operationId: readyz
      summary: Readiness probe
      description: |
        `200` once every map stored at start is restored (or quarantined as `unavailable`, which
        does not hold readiness back); `503` with `Retry-After: 1` while the server, already
        listening, still restores them (docs/operations.md). Public like `/healthz` (no token, not
        rate limited): it tells only counts and the id of the map being restored, never names,
        versions or sizes (docs/security.md). Maps created since the start count as ready.
      responses:
        "200":
          description: Every stored map is restored.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Readiness"
              example:
                ready: true
                maps: {total: 3, ready: 2, loading: 0, unavailable: 1}
                load_s: 1.931
        "503":
          description: Maps are still being restored; `Retry-After` (seconds).
          headers:
            Retry-After:
              schema: {type: integer}
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Readiness"
              example:
                ready: false
                maps: {total: 3, ready: 1, loading: 2, unavailable: 0}
                loading_map: 2
                load_s: 0.412
                error:
                  code: not_ready
                  message: "restoring the stored maps: 1 of 3 done, map 2 loading"

  /metrics:
    get:
      tags: [meta]
      operationId: getMetrics
      summary: Prometheus metrics (text exposition format 0.0.4)
      description: |
        Requests by route pattern and status, latency histograms, bytes in and out, streaming
        sessions (frames received, fused, rejected; queue depth), versions per map, database size,
        process memory and descriptors, open connections. Scope `server:admin` when auth is on.
        Every response carries `X-Request-Id` (the client's when 1–128 characters of
        `[A-Za-z0-9._:-]`, else a new one). Names and labels: docs/metrics.md.
      responses:
        "200":
          description: The metrics.
          content:
            text/plain:
              schema: {type: string}
              example: |
                # TYPE mapfuse_http_requests_total counter
                mapfuse_http_requests_total{method="GET",route="/v1/maps/{id}",status="200"} 7

  /v1/info:
    get:
      tags: [meta]
      operationId: getInfo
      summary: Server version, API version, diff format and limits
      responses:
        "200":
          description: Server information.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Info"
              example:
                server: mapfused
                server_version: 0.1.0
                api_version: v1
                diff_format: MFD1
                limits:
                  max_body_bytes: 268435456
                  max_points_per_request: 20000000
                  max_rays_per_request: 1000000
                  max_voxels_per_response: 2000000
                  max_grid_cells: 64000000
                resolution_m:
                  min: 0.001
                  max: 10.0

  /v1/maps:
    post:
      tags: [maps]
      operationId: createMap
      summary: Create a map
      description: |
        Creates an empty map at version 0. `sensor_model` is optional; missing members take the
        defaults shown in the `SensorModel` schema. The resolution and the sensor model cannot be
        changed later.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: "#/components/schemas/MapCreate"
            examples:
              minimal:
                value:
                  name: lab
                  resolution_m: 0.05
              withSensorModel:
                value:
                  name: warehouse
                  resolution_m: 0.1
                  sensor_model:
                    prob_hit: 0.75
                    prob_miss: 0.35
      responses:
        "201":
          description: Created.
          headers:
            Location:
              description: The new map's URL, `/v1/maps/{id}`.
              schema:
                type: string
              example: /v1/maps/1
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Map"
              examples:
                newMap:
                  $ref: "#/components/examples/NewMap"
        "400":
          description: |
            `invalid_json`, `unknown_field`, `invalid_name`, `invalid_resolution` (missing or out
            of [0.001, 10]), `invalid_field` (`resolution_m` not a number, `sensor_model` not an
            object or a value not a number), `invalid_sensor_model`.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              examples:
                invalidResolution:
                  value:
                    error:
                      code: invalid_resolution
                      message: resolution_m must be in [0.001, 10]
                invalidSensorModel:
                  value:
                    error:
                      code: invalid_sensor_model
                      message: sensor_model.prob_hit must be in (0.5, 1) (got 0.400000)
                unknownField:
                  value:
                    error:
                      code: unknown_field
                      message: unknown field 'x' in map
        "413":
          $ref: "#/components/responses/PayloadTooLarge"
        "415":
          $ref: "#/components/responses/UnsupportedMediaType"
        "500":
          $ref: "#/components/responses/ServerError"
    get:
      tags: [maps]
      operationId: listMaps
      summary: List all maps
      description: Every map, ordered by id, with its latest version and statistics.
      responses:
        "200":
          description: The maps.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/MapList"
              example:
                maps:
                  - id: 1
                    name: lab
                    resolution_m: 0.05
                    sensor_model:
                      prob_hit: 0.7
                      prob_miss: 0.4
                      clamp_min: 0.1192
                      clamp_max: 0.971
                      occupancy_threshold: 0.5
                    version: 4
                    created: "2026-12-12T07:23:29.825Z"
                    updated: "2026-12-12T07:24:39.871Z"
                    stats:
                      leaves: 241
                      nodes: 438
                      memory_bytes: 19936
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      tags: [maps]
      operationId: getMap
      summary: Get a map
      responses:
        "200":
          description: The map.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Map"
              examples:
                newMap:
                  $ref: "#/components/examples/NewMap"
        "404":
          $ref: "#/components/responses/MapNotFound"
        "500":
          $ref: "#/components/responses/ServerError"
    patch:
      tags: [maps]
      operationId: renameMap
      summary: Rename a map
      description: Only `name` can change; it updates `updated` but creates no version.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: "#/components/schemas/MapUpdate"
            example:
              name: lab-2
      responses:
        "200":
          description: The renamed map.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Map"
              example:
                id: 1
                name: lab-2
                resolution_m: 0.05
                sensor_model:
                  prob_hit: 0.7
                  prob_miss: 0.4
                  clamp_min: 0.1192
                  clamp_max: 0.971
                  occupancy_threshold: 0.5
                version: 0
                created: "2026-12-12T07:21:29.349Z"
                updated: "2026-12-12T07:24:40.558Z"
                stats:
                  leaves: 0
                  nodes: 0
                  memory_bytes: 320
        "400":
          description: "`invalid_json`, `unknown_field`, `invalid_name`."
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              example:
                error:
                  code: invalid_name
                  message: name must have 1 to 200 bytes
        "404":
          $ref: "#/components/responses/MapNotFound"
        "413":
          $ref: "#/components/responses/PayloadTooLarge"
        "415":
          $ref: "#/components/responses/UnsupportedMediaType"
        "500":
          $ref: "#/components/responses/ServerError"
    delete:
      tags: [maps]
      operationId: deleteMap
      summary: Delete a map and its whole history
      description: Waits for an in-flight write of the map to finish, then deletes the map, every version and snapshot.
      responses:
        "204":
          description: Deleted (no body).
        "404":
          $ref: "#/components/responses/MapNotFound"
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}/scans:
    parameters:
      - $ref: "#/components/parameters/MapId"
    post:
      tags: [scans]
      operationId: insertScan
      summary: Insert a point-cloud scan (creates a version)
      description: |
        Integrates one scan taken from a sensor `origin`: each end point marks its voxel occupied
        (`prob_hit`) and the voxels on the ray from the origin marked free (`prob_miss`), as
        OctoMap's `insertPointCloud` with discrete updates (end points in the same voxel count
        once). With `max_range_m`, end points farther than `max_range_m` from the origin are not
        marked occupied; only the first `max_range_m` metres of their rays are marked free.

        The body may be:

        * `application/json` (or no `Content-Type`): the `ScanRequest` object. `origin`,
          `max_range_m` and `robot` query parameters are ignored.
        * `application/octet-stream`: the points as packed little-endian float32 triples
          `x0 y0 z0 x1 y1 z1 …` (12 bytes per point, no header; body length must be a multiple
          of 12, `invalid_binary` otherwise; an empty body is zero points). The `origin` query
          parameter is **required**.
        * `application/x-pcd` (or `application/pcd`): a PCD file (any variant PCL reads: ascii,
          binary, binary_compressed) with `x y z` fields. `origin` defaults to `0,0,0`.
        * `application/x-ply` (or `application/ply`): a PLY file with `x y z` vertex properties.
          `origin` defaults to `0,0,0`.

        In PCD / PLY files, points with a NaN coordinate ("no return" in organised clouds) are
        skipped and counted in `skipped_points`; an infinite coordinate rejects the request
        (`invalid_points`). In JSON and binary bodies every coordinate must be finite.

        The version's `source` record (see `GET /v1/maps/{id}/versions`) gets
        `{"kind":"scan","format":"json"|"f32"|"pcd"|"ply","points":n,"origin":[x,y,z],"remote":ip}`,
        plus `robot` from the query parameter (non-JSON bodies) or the keys of the JSON `source`
        object.

        If the scan changes no leaf, no version is created: the response carries the current
        version and `changed_leaves: 0`. Otherwise it answers after the new version is durable.
      parameters:
        - name: origin
          in: query
          required: false
          description: |
            Sensor origin `x,y,z` in metres, for non-JSON bodies. Required for
            `application/octet-stream`; defaults to `0,0,0` for PCD / PLY. Malformed:
            `invalid_parameter`; not finite as float32: `invalid_origin`; outside the volume:
            `out_of_bounds`.
          schema:
            type: string
            example: "0,0,0.3"
        - name: max_range_m
          in: query
          required: false
          description: Maximum sensor range in metres (> 0), for non-JSON bodies. Default no limit.
          schema:
            type: number
            exclusiveMinimum: true
            minimum: 0
            example: 30
        - name: robot
          in: query
          required: false
          description: Free text recorded as `robot` in the version's `source`, for non-JSON bodies.
          schema:
            type: string
            example: r1
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: "#/components/schemas/ScanRequest"
            example:
              origin: [0, 0, 0.3]
              points:
                - [1.0, 0.0, 0.3]
                - [1.0, 0.05, 0.3]
              max_range_m: 30
              source:
                robot: r1
          application/octet-stream:
            schema:
              type: string
              format: binary
              description: Little-endian float32 x, y, z triples, 12 bytes per point, no header.
          application/x-pcd:
            schema:
              type: string
              format: binary
              description: A PCD file with x, y, z fields.
          application/pcd:
            schema:
              type: string
              format: binary
              description: Alias of application/x-pcd.
          application/x-ply:
            schema:
              type: string
              format: binary
              description: A PLY file with x, y, z vertex properties.
          application/ply:
            schema:
              type: string
              format: binary
              description: Alias of application/x-ply.
      responses:
        "200":
          description: The scan was integrated (new version, durable) or changed nothing (current version).
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/ScanResult"
              examples:
                newVersion:
                  value:
                    version: 1
                    changed_leaves: 29
                    points: 2
                    skipped_points: 0
                pcdWithNaN:
                  value:
                    version: 3
                    changed_leaves: 56
                    points: 2
                    skipped_points: 1
                noChange:
                  summary: Nothing changed, no version created
                  value:
                    version: 1
                    changed_leaves: 0
                    points: 0
                    skipped_points: 0
        "400":
          description: |
            `invalid_json`, `unknown_field`, `invalid_field` (`origin`/`points` missing or
            malformed, `max_range_m` ≤ 0, `source` not an object), `invalid_points`,
            `invalid_origin`, `out_of_bounds`, `invalid_parameter` (`origin` query malformed or
            missing for a binary scan), `invalid_binary`, `invalid_cloud`.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              examples:
                outOfBounds:
                  value:
                    error:
                      code: out_of_bounds
                      message: a point is outside the map's representable volume
                missingOrigin:
                  value:
                    error:
                      code: invalid_parameter
                      message: origin=x,y,z is required for binary scans
                invalidBinary:
                  value:
                    error:
                      code: invalid_binary
                      message: scan body must be a whole number of float32 x,y,z triples (5 bytes)
                invalidCloud:
                  value:
                    error:
                      code: invalid_cloud
                      message: PCL could not read the PLY file
        "404":
          $ref: "#/components/responses/MapNotFound"
        "409":
          $ref: "#/components/responses/VersionConflict"
        "413":
          description: "`payload_too_large`, `too_many_points` (over `max_points_per_request`)."
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              example:
                error:
                  code: too_many_points
                  message: too many points
        "415":
          $ref: "#/components/responses/UnsupportedMediaType"
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}/query/points:
    parameters:
      - $ref: "#/components/parameters/MapId"
    post:
      tags: [queries]
      operationId: queryPoints
      summary: State and occupancy probability of the voxels containing points
      description: |
        For each point, the state (`unknown`, `free`, `occupied`) and occupancy probability of
        the voxel containing it. Unknown space — including points outside the representable
        volume — answers `unknown` with probability `0.5`.

        **JSON** (`application/json` or no `Content-Type`): body `PointQueryRequest`; the
        version may be given in the body (`version`, wins) or the query.

        **Binary** (`application/octet-stream`): body of packed little-endian float32 `x y z`
        triples (12 bytes per point, no header; not a multiple of 12: `invalid_binary`; NaN or
        infinite: `invalid_points`); the version only by the `version` query parameter. The
        response is `application/octet-stream`, little-endian, `24 + 5·count` bytes:

        | offset | size | content |
        |---|---|---|
        | 0 | 4 | magic `MFQ1` (ASCII) |
        | 4 | 4 | reserved, zero |
        | 8 | 8 | `version` answered, uint64 |
        | 16 | 8 | `count` of points, uint64 (= request points) |
        | 24 | count × 1 | state per point, uint8: 0 unknown, 1 free, 2 occupied |
        | 24 + count | count × 4 | occupancy probability per point, float32 (0.5 when unknown) |

        The probability array starts at offset `24 + count`, which is not 4-byte aligned in
        general. The `X-Mapfuse-Version` header repeats the version.
      parameters:
        - $ref: "#/components/parameters/Version"
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: "#/components/schemas/PointQueryRequest"
            example:
              points:
                - [1.0, 0.0, 0.0]
                - [0.5, 0.0, 0.0]
                - [5.0, 5.0, 5.0]
          application/octet-stream:
            schema:
              type: string
              format: binary
              description: Little-endian float32 x, y, z triples, 12 bytes per point, no header.
      responses:
        "200":
          description: One result per point, in request order.
          headers:
            X-Mapfuse-Version:
              $ref: "#/components/headers/XMapfuseVersion"
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/PointQueryResult"
              example:
                version: 1
                results:
                  - state: occupied
                    probability: 0.699999988079071
                  - state: free
                    probability: 0.4000000059604645
                  - state: unknown
                    probability: 0.5
            application/octet-stream:
              schema:
                type: string
                format: binary
                description: |
                  `MFQ1` response (little-endian): magic `MFQ1`, 4 reserved zero bytes, uint64
                  version, uint64 count, count × uint8 state (0 unknown, 1 free, 2 occupied),
                  count × float32 probability. Only sent for an `application/octet-stream`
                  request; the `X-Mapfuse-Version` header is set.
        "400":
          description: |
            `invalid_json`, `unknown_field`, `invalid_field` (`points` missing or malformed,
            body `version` not a non-negative integer), `invalid_points`, `invalid_binary`,
            `invalid_parameter` (`version` query).
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              example:
                error:
                  code: invalid_field
                  message: points is required
        "404":
          $ref: "#/components/responses/MapOrVersionNotFound"
        "413":
          description: "`payload_too_large`, `too_many_points`."
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              example:
                error:
                  code: too_many_points
                  message: points has more than 20000000 points
        "415":
          $ref: "#/components/responses/UnsupportedMediaType"
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}/query/rays:
    parameters:
      - $ref: "#/components/parameters/MapId"
    post:
      tags: [queries]
      operationId: queryRays
      summary: Cast rays to the first occupied voxel
      description: |
        Casts each ray (OctoMap `castRay`) from `origin` along `direction` up to `max_range_m`.
        Result per ray:

        * `stopped: "occupied"`, `hit: true` — `point` is the centre of the first occupied voxel.
        * `stopped: "unknown"`, `hit: false` — only with `ignore_unknown: false`: the ray reached
          an unknown voxel first; `point` is its centre.
        * `stopped: "max_range"`, `hit: false` — the ray reached `max_range_m` (or left the map's
          volume) without a hit; `point` is the centre of the voxel where it stopped.

        `distance_m` is the distance from `origin` to `point` (a voxel centre, so it can exceed
        `max_range_m` by up to a voxel). With `ignore_unknown: true` (default) unknown voxels
        are traversed as free. The version may be given in the body (wins) or the query.
      parameters:
        - $ref: "#/components/parameters/Version"
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: "#/components/schemas/RayQueryRequest"
            example:
              rays:
                - origin: [0, 0, 0]
                  direction: [1, 0, 0]
                  max_range_m: 3
                - origin: [0, 0, 0]
                  direction: [0, 1, 0]
                  max_range_m: 2
              ignore_unknown: false
      responses:
        "200":
          description: One result per ray, in request order.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/RayQueryResult"
              example:
                version: 1
                results:
                  - hit: true
                    point: [1.024999976158142, 0.02500000037252903, 0.02500000037252903]
                    distance_m: 1.0256095510287748
                    stopped: occupied
                  - hit: false
                    point: [0.02500000037252903, 0.07500000298023224, 0.02500000037252903]
                    distance_m: 0.08291562267924994
                    stopped: unknown
        "400":
          description: |
            `invalid_json`, `unknown_field`, `invalid_field` (`rays` not an array, a ray not an
            object or missing `origin`/`direction`, zero `direction`, `max_range_m` outside
            (0, 100000], `ignore_unknown` not a boolean, body `version`), `out_of_bounds` (ray
            origin outside the volume), `invalid_parameter` (`version` query).
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              examples:
                zeroDirection:
                  value:
                    error:
                      code: invalid_field
                      message: rays[0].direction must not be zero
                outOfBounds:
                  value:
                    error:
                      code: out_of_bounds
                      message: ray origin outside the map volume
        "404":
          $ref: "#/components/responses/MapOrVersionNotFound"
        "413":
          description: "`payload_too_large`, `too_many_rays` (over `max_rays_per_request`)."
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              example:
                error:
                  code: too_many_rays
                  message: too many rays
        "415":
          $ref: "#/components/responses/UnsupportedMediaType"
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}/query/segments:
    parameters:
      - $ref: "#/components/parameters/MapId"
    post:
      tags: [queries]
      operationId: querySegments
      summary: Voxel states along line segments (e.g. walls crossed)
      description: |
        Walks the voxels from the voxel of `from` to the voxel of `to` (both included) and
        counts them by state. `occupied_runs` counts maximal runs of consecutive occupied voxels
        (walls crossed); `occupied_length_m` is the length of the segment inside occupied
        voxels; `length_m` is `|to − from|`. The version may be given in the body (wins) or the
        query. The number of segments shares the `max_rays_per_request` limit.
      parameters:
        - $ref: "#/components/parameters/Version"
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: "#/components/schemas/SegmentQueryRequest"
            example:
              segments:
                - from: [0, 0.025, 0.025]
                  to: [2, 0.025, 0.025]
      responses:
        "200":
          description: One result per segment, in request order.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/SegmentQueryResult"
              example:
                version: 1
                results:
                  - occupied: 1
                    free: 20
                    unknown: 19
                    occupied_runs: 1
                    occupied_length_m: 0.04999999999999982
                    length_m: 2.0
        "400":
          description: |
            `invalid_json`, `unknown_field`, `invalid_field` (`segments` not an array, a segment
            not an object or missing `from`/`to`, body `version`), `out_of_bounds` (an end outside
            the volume), `invalid_parameter` (`version` query).
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              example:
                error:
                  code: out_of_bounds
                  message: segment end is outside the map's representable volume
        "404":
          $ref: "#/components/responses/MapOrVersionNotFound"
        "413":
          description: |
            `payload_too_large`, `too_many_segments` (over `max_rays_per_request`),
            `segment_too_long` (more voxels than `max_points_per_request`).
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              example:
                error:
                  code: too_many_segments
                  message: too many segments
        "415":
          $ref: "#/components/responses/UnsupportedMediaType"
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}/voxels:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      tags: [exports]
      operationId: listVoxels
      summary: List known octree leaves (voxels) in a box
      description: |
        Lists the octree leaves intersecting `bbox` with the requested state, in octree order.
        Unknown space is never listed. A pruned leaf stands for a cube of `size_m` =
        2^k × resolution. At most `limit` leaves are returned (capped at
        `max_voxels_per_response`); `truncated: true` means more matching leaves existed and the
        list was cut at `limit`. `probability` is the leaf's occupancy probability.
      parameters:
        - name: bbox
          in: query
          required: false
          description: |
            `min_x,min_y,min_z,max_x,max_y,max_z` in metres; each max ≥ its min
            (`invalid_parameter` otherwise). Default: the whole map. Clamped to the volume.
          schema:
            type: string
            example: "-2,-2,0,2,2,1.5"
        - name: state
          in: query
          required: false
          description: Which leaves to list.
          schema:
            type: string
            enum: [occupied, free, all]
            default: occupied
        - name: limit
          in: query
          required: false
          description: Maximum number of leaves; values above `max_voxels_per_response` are capped to it.
          schema:
            type: integer
            format: int64
            minimum: 0
            default: 2000000
        - $ref: "#/components/parameters/Version"
      responses:
        "200":
          description: The leaves.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/VoxelList"
              example:
                version: 1
                resolution_m: 0.05
                count: 2
                truncated: false
                voxels:
                  - center: [1.024999976158142, 0.02500000037252903, 0.02500000037252903]
                    size_m: 0.05
                    probability: 0.69999999724559
                    state: occupied
                  - center: [1.024999976158142, 0.07500000298023224, 0.02500000037252903]
                    size_m: 0.05
                    probability: 0.69999999724559
                    state: occupied
        "400":
          $ref: "#/components/responses/InvalidParameter"
        "404":
          $ref: "#/components/responses/MapOrVersionNotFound"
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}/grid:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      tags: [exports]
      operationId: getGrid
      summary: 2D occupancy grid (projection of a z slab)
      description: |
        Projects the leaves overlapping the slab [`z_min`, `z_max`] onto the xy plane: a cell is
        occupied if any occupied leaf of its column is in the slab, free if any free leaf and
        none occupied, unknown otherwise. The grid covers the map's known xy extent (the whole
        tree, whatever the slab), one cell per voxel at the map's resolution; an empty map gives
        a 0 × 0 grid. Refused with `413 grid_too_large` when that extent has more than
        `max_grid_cells` cells (`max_json_grid_cells`, 4000000, for `format=json`), counted
        before anything is built.

        Formats (ROS `map_server` conventions):

        * `json` — `GridJson`: `data` is row-major, **row 0 = lowest y**, column 0 = lowest x,
          values `-1` unknown, `0` free, `100` occupied (`nav_msgs/OccupancyGrid`); `origin` is
          the world x, y of the lower-left corner of cell (0, 0).
        * `pgm` — binary P5 PGM, maxval 255, **top row = highest y**: `0` occupied, `254` free,
          `205` unknown (map_server trinary, `negate: 0`).
        * `png` — 8-bit greyscale PNG with the PGM's pixel values and row order. An empty map
          yields an empty (0-byte) body.
        * `yaml` — map_server metadata for the PGM:
          `image: map-{id}-v{version}.pgm`, `mode: trinary`, `resolution`,
          `origin: [x, y, 0.0]`, `negate: 0`, `occupied_thresh: 0.65`, `free_thresh: 0.196`.
          Fetch the PGM with the same `version` to pair them.

        `json` answers the version in its `version` field; the other formats in the
        `X-Mapfuse-Version` header.
      parameters:
        - name: z_min
          in: query
          required: false
          description: "Lower bound of the slab in metres (default -1e9, i.e. everything)."
          schema:
            type: number
            default: -1000000000
        - name: z_max
          in: query
          required: false
          description: Upper bound of the slab in metres, ≥ `z_min` (default 1e9).
          schema:
            type: number
            default: 1000000000
        - name: format
          in: query
          required: false
          schema:
            type: string
            enum: [json, pgm, png, yaml]
            default: json
        - name: values
          in: query
          required: false
          description: |
            `json` only. `trinary` (default): `0` / `100` as above. `percent`: each known cell
            holds the occupancy probability of its column's most occupied leaf in the slab, in
            percent rounded (`0`–`100`; occupied where above the map's occupancy threshold) — the
            `nav_msgs/OccupancyGrid` meaning of `data`, and what `mapfuse eval entropy` scores.
            Another format with `percent` is `400 invalid_parameter`.
          schema:
            type: string
            enum: [trinary, percent]
            default: trinary
        - $ref: "#/components/parameters/Version"
      responses:
        "200":
          description: The grid.
          headers:
            X-Mapfuse-Version:
              $ref: "#/components/headers/XMapfuseVersion"
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/GridJson"
              example:
                version: 1
                width: 21
                height: 2
                resolution_m: 0.05
                origin: [0.0, 0.0]
                data: [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 100,
                       -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, 0, 0, 0, 0, 0, 0, 0, 100]
            image/x-portable-graymap:
              schema:
                type: string
                format: binary
                description: "P5 PGM: header `P5\\n{width} {height}\\n255\\n`, then width × height bytes, top row = highest y; 0 occupied, 254 free, 205 unknown."
            image/png:
              schema:
                type: string
                format: binary
                description: 8-bit greyscale PNG, same pixels as the PGM (empty body for an empty map).
            application/yaml:
              schema:
                type: string
              example: |
                image: map-1-v1.pgm
                mode: trinary
                resolution: 0.05
                origin: [0, 0, 0.0]
                negate: 0
                occupied_thresh: 0.65
                free_thresh: 0.196
        "400":
          $ref: "#/components/responses/InvalidParameter"
        "404":
          $ref: "#/components/responses/MapOrVersionNotFound"
        "413":
          description: "`grid_too_large`."
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              example:
                error:
                  code: grid_too_large
                  message: grid too large
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}/octomap.bt:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      tags: [exports]
      operationId: exportOctomapBinary
      summary: Export as an OctoMap binary tree (.bt)
      description: |
        OctoMap `writeBinary` of the map: maximum-likelihood and pruned, so each leaf is only
        occupied or free (probabilities are lost). Readable by `octomap::OcTree::readBinary`,
        `octovis` and `octomap_server`.
      parameters:
        - $ref: "#/components/parameters/Version"
      responses:
        "200":
          description: The .bt file.
          headers:
            X-Mapfuse-Version:
              $ref: "#/components/headers/XMapfuseVersion"
            Content-Disposition:
              description: '`attachment; filename="map-{id}-v{version}.bt"`'
              schema:
                type: string
              example: attachment; filename="map-1-v1.bt"
          content:
            application/octet-stream:
              schema:
                type: string
                format: binary
                description: "OctoMap .bt, starting with the line `# Octomap OcTree binary file`."
        "400":
          $ref: "#/components/responses/InvalidParameter"
        "404":
          $ref: "#/components/responses/MapOrVersionNotFound"
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}/octomap.ot:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      tags: [exports]
      operationId: exportOctomapFull
      summary: Export as a full OctoMap tree (.ot)
      description: OctoMap `write` of the map (type `OcTree`), with every node's log-odds value. Lossless.
      parameters:
        - $ref: "#/components/parameters/Version"
      responses:
        "200":
          description: The .ot file.
          headers:
            X-Mapfuse-Version:
              $ref: "#/components/headers/XMapfuseVersion"
            Content-Disposition:
              description: '`attachment; filename="map-{id}-v{version}.ot"`'
              schema:
                type: string
              example: attachment; filename="map-1-v1.ot"
          content:
            application/octet-stream:
              schema:
                type: string
                format: binary
                description: "OctoMap .ot, starting with the line `# Octomap OcTree file`."
        "400":
          $ref: "#/components/responses/InvalidParameter"
        "404":
          $ref: "#/components/responses/MapOrVersionNotFound"
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}/cloud.pcd:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      tags: [exports]
      operationId: exportCloud
      summary: Export occupied voxel centres as a PCD point cloud
      description: |
        A binary PCD v0.7 file with one `x y z` float32 point per occupied voxel centre at the
        map's resolution (pruned leaves are expanded into all their voxels). Header:
        `# .PCD v0.7 - Point Cloud Data file format`, `VERSION 0.7`, `FIELDS x y z`,
        `SIZE 4 4 4`, `TYPE F F F`, `COUNT 1 1 1`, `WIDTH n`, `HEIGHT 1`,
        `VIEWPOINT 0 0 0 1 0 0 0`, `POINTS n`, `DATA binary`, then n × 12 bytes. Refused with
        `413 too_many_points` when the cloud would exceed `max_points_per_request`.
      parameters:
        - $ref: "#/components/parameters/Version"
      responses:
        "200":
          description: The PCD file.
          headers:
            X-Mapfuse-Version:
              $ref: "#/components/headers/XMapfuseVersion"
          content:
            application/x-pcd:
              schema:
                type: string
                format: binary
        "400":
          $ref: "#/components/responses/InvalidParameter"
        "404":
          $ref: "#/components/responses/MapOrVersionNotFound"
        "413":
          description: "`too_many_points`."
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              example:
                error:
                  code: too_many_points
                  message: the cloud has more points than the point limit
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}/octomap:
    parameters:
      - $ref: "#/components/parameters/MapId"
    post:
      tags: [import]
      operationId: importOctomap
      summary: Replace the map's content with an OctoMap file (creates a version)
      description: |
        The body is an OctoMap `.bt` (first line `# Octomap OcTree binary file`) or `.ot` (first
        line `# Octomap OcTree file`, tree type `OcTree`) file; the format is detected from the
        first line. The map's content is **replaced** by the file's tree as one new version whose
        `changed_leaves` counts the leaves that differ; the map keeps its own sensor model. The
        file's resolution must equal the map's (`400 resolution_mismatch`). A `.bt` file holds
        only occupied / free per leaf: its leaves import at the clamping bounds (`clamp_max` /
        `clamp_min`). A file identical to the current content creates no version
        (`changed_leaves: 0`, current version). The version's `source` is
        `{"kind":"import","format":"bt"|"ot","bytes":n,"remote":ip}`.
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema:
              type: string
              format: binary
              description: An OctoMap .bt or .ot file. A request without Content-Type is accepted too.
      responses:
        "200":
          description: Imported (new version, durable) or identical (current version).
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/ImportResult"
              examples:
                imported:
                  value:
                    version: 1
                    changed_leaves: 166
                identical:
                  value:
                    version: 2
                    changed_leaves: 0
        "400":
          description: "`invalid_octomap`, `resolution_mismatch`."
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              examples:
                invalidOctomap:
                  value:
                    error:
                      code: invalid_octomap
                      message: body is neither an OctoMap .bt nor an .ot file
                resolutionMismatch:
                  value:
                    error:
                      code: resolution_mismatch
                      message: file resolution 0.05 m differs from the map's 0.1 m
        "404":
          $ref: "#/components/responses/MapNotFound"
        "409":
          $ref: "#/components/responses/VersionConflict"
        "413":
          $ref: "#/components/responses/PayloadTooLarge"
        "415":
          $ref: "#/components/responses/UnsupportedMediaType"
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}/versions:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      tags: [history]
      operationId: listVersions
      summary: Version history
      description: |
        The versions `from` ≤ v ≤ `to` in ascending order (an empty list when `from` > `to`).
        Version 0 is the creation (`source: {"kind":"create"}`). `source` is the JSON record
        written by the request that made the version: `kind` `create`, `scan` (`format`
        `json`/`f32`/`pcd`/`ply`, `points`, `origin`, `remote`, optional `robot` and, for JSON
        scans, the client's `source` keys) or `import` (`format` `bt`/`ot`, `bytes`, `remote`).
        `diff_bytes` is the size of the version's compressed change set in the store;
        `snapshot` tells whether a full snapshot is stored at that version.
      parameters:
        - name: from
          in: query
          required: false
          description: First version (inclusive).
          schema:
            type: integer
            format: int64
            minimum: 0
            default: 0
        - name: to
          in: query
          required: false
          description: Last version (inclusive). Default the latest.
          schema:
            type: integer
            format: int64
            minimum: 0
      responses:
        "200":
          description: The versions.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/VersionList"
              example:
                map_id: 1
                versions:
                  - version: 0
                    time: "2026-12-12T07:23:29.825Z"
                    time_ms: 1797060209825
                    changed_leaves: 0
                    source:
                      kind: create
                    snapshot: false
                    diff_bytes: 25
                  - version: 1
                    time: "2026-12-12T07:23:29.897Z"
                    time_ms: 1797060209897
                    changed_leaves: 29
                    source:
                      kind: scan
                      format: json
                      points: 2
                      origin: [0.0, 0.0, 0.0]
                      remote: 127.0.0.1
                      robot: r1
                    snapshot: false
                    diff_bytes: 76
        "400":
          $ref: "#/components/responses/InvalidParameter"
        "404":
          $ref: "#/components/responses/MapNotFound"
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}/stream:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      tags: [streaming]
      operationId: openStream
      summary: Open a WebSocket streaming session (protocol mapfuse.v1)
      description: |
        Upgrades to a WebSocket with subprotocol `mapfuse.v1`; the messages are specified in
        docs/protocol.md (hello/welcome, binary sensor frames, acks with map versions, stats,
        flush, bye, resume). Scope `maps:write`. Before the upgrade the server answers plain HTTP
        errors: 404 `map_not_found` for an unknown map, 400 `unsupported_protocol` when the
        `Sec-WebSocket-Protocol` header does not offer `mapfuse.v1`. Deleting the map ends its
        sessions (close 4004).
      parameters:
        - name: Upgrade
          in: header
          required: true
          schema: {type: string, enum: [websocket]}
        - name: Sec-WebSocket-Protocol
          in: header
          required: true
          schema: {type: string, example: mapfuse.v1}
      responses:
        "101":
          description: Switching protocols; the WebSocket session begins.
        "400":
          description: The subprotocol is missing or unknown.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
              example: {"error": {"code": "unsupported_protocol", "message": "the WebSocket subprotocol must be mapfuse.v1"}}
        "404":
          description: Unknown map.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
              example: {"error": {"code": "map_not_found", "message": "map 42 not found"}}
  /v1/maps/{id}/diff:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      tags: [history]
      operationId: getDiff
      summary: Change set between two versions (MFD1, zstd)
      description: |
        The change set that turns version `from` into version `to`, in the `MFD1` format
        ([docs/formats/diff.md](../formats/diff.md)), compressed as one zstd frame (with
        checksum). Applying diff(a, b) to version a gives version b exactly; `from` > `to` gives
        the inverse change set; `from` = `to` gives an empty one (count 0); `from` = 0 (the
        default) gives the whole map at `to`. Response headers: `X-Mapfuse-From`,
        `X-Mapfuse-To` (the versions served) and `X-Mapfuse-Changes` (number of entries).
        There is no `X-Mapfuse-Version` header on this route.
      parameters:
        - name: from
          in: query
          required: false
          description: Version to start from; 0 (default) is the empty map.
          schema:
            type: integer
            format: int64
            minimum: 0
            default: 0
        - name: to
          in: query
          required: true
          description: Version to arrive at.
          schema:
            type: integer
            format: int64
            minimum: 0
      responses:
        "200":
          description: The compressed change set.
          headers:
            X-Mapfuse-From:
              description: The `from` version of the change set.
              schema:
                type: integer
                format: int64
              example: 0
            X-Mapfuse-To:
              description: The `to` version of the change set.
              schema:
                type: integer
                format: int64
              example: 1
            X-Mapfuse-Changes:
              description: Number of entries (changed node addresses) in the change set.
              schema:
                type: integer
                format: int64
              example: 29
          content:
            application/zstd:
              schema:
                type: string
                format: binary
                description: |
                  One zstd frame whose content is an MFD1 change set (little-endian): magic
                  `MFD1`, uint64 count, count delta-coded LEB128 packed addresses
                  (`morton << 5 | depth`), count flag bytes (bit 0 before is a leaf, bit 1 after
                  is a leaf), float32 before log-odds, float32 after log-odds. See
                  docs/formats/diff.md.
        "400":
          description: "`invalid_parameter` (`to` missing, `from`/`to` not a non-negative integer)."
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              example:
                error:
                  code: invalid_parameter
                  message: to is required
        "404":
          $ref: "#/components/responses/MapOrVersionNotFound"
        "500":
          $ref: "#/components/responses/ServerError"

  /v1/maps/{id}/initial-guess:
    parameters:
      - $ref: "#/components/parameters/MapId"
    post:
      tags: [merging]
      operationId: uploadInitialGuess
      summary: Upload an initial-guess model (mesh or cloud)
      description: |
        The body is the model file: a mesh (STL binary or ASCII, OBJ, OFF, PLY with faces) or a
        cloud (PCD, PLY without faces, XYZ text). The format comes from `format`, else the
        Content-Type (`model/stl`, `model/obj`, `application/x-ply`, `application/x-pcd`…), else
        the bytes. The model is placed by `T_map_model` after scaling its units to metres; meshes
        are sampled on their surfaces with spacing resolution/2 (every surface voxel gets a sample;
        `docs/merging.md`) and, when closed, the voxels they enclose are counted. The file is stored
        (zstd) with its own id; several per map. Uploading does not change the map.
      parameters:
        - {name: format, in: query, schema: {type: string, enum: [stl, obj, off, ply, pcd, xyz]}}
        - {name: name, in: query, schema: {type: string, maxLength: 200}}
        - {name: units, in: query, description: "Model units (default m).", schema: {type: string, enum: [m, cm, mm, in, ft]}}
        - {name: scale, in: query, description: "Metres per model unit (instead of units), > 0.", schema: {type: number}}
        - name: T_map_model
          in: query
          description: "The model's pose in the map: 16 (or 12) comma-separated numbers, row-major; rotation orthonormal."
          schema: {type: string}
          example: "1,0,0,2.5,0,1,0,0,0,0,1,0,0,0,0,1"
        - {name: translation, in: query, description: "x,y,z (instead of T_map_model).", schema: {type: string}}
        - {name: rpy_deg, in: query, description: "roll,pitch,yaw in degrees, R = Rz(yaw) Ry(pitch) Rx(roll).", schema: {type: string}}
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
      responses:
        "201":
          description: Stored.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/InitialGuess"}
        "400":
          description: "`invalid_mesh` (unreadable, empty, only degenerate triangles, non-finite), `invalid_cloud`, `unknown_format`, `invalid_transform`, `invalid_parameter`, `out_of_bounds` (beyond the map's representable volume)."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "404": {$ref: "#/components/responses/MapNotFound"}
        "413":
          description: "`initial_guess_too_large`: more surface samples or enclosed voxels than the point limit (usually wrong units)."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
    get:
      tags: [merging]
      operationId: listInitialGuesses
      summary: The map's initial guesses
      responses:
        "200":
          description: Ascending by id.
          content:
            application/json:
              schema:
                type: object
                properties:
                  initial_guesses:
                    type: array
                    items: {$ref: "#/components/schemas/InitialGuess"}
        "404": {$ref: "#/components/responses/MapNotFound"}
  /v1/maps/{id}/initial-guess/{ig}:
    parameters:
      - $ref: "#/components/parameters/MapId"
      - {name: ig, in: path, required: true, schema: {type: integer, format: int64, minimum: 1}}
    get:
      tags: [merging]
      operationId: getInitialGuess
      summary: One initial guess
      responses:
        "200":
          description: The model's record.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/InitialGuess"}
        "404":
          description: "`map_not_found`, `initial_guess_not_found` (unknown, or another map's)."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
    delete:
      tags: [merging]
      operationId: deleteInitialGuess
      summary: Delete an initial guess (merged versions stay)
      responses:
        "204": {description: Deleted.}
        "404":
          description: "`map_not_found`, `initial_guess_not_found`."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
  /v1/maps/{id}/initial-guess/{ig}/align:
    parameters:
      - $ref: "#/components/parameters/MapId"
      - {name: ig, in: path, required: true, schema: {type: integer, format: int64, minimum: 1}}
    post:
      tags: [merging]
      operationId: alignInitialGuess
      summary: Align the model to the measured cloud (PCL ICP / GICP)
      description: |
        Registers the placed model (its surface samples, or its points) to the map's measured
        cloud (the centre of every recorded end-point voxel), starting from the stored
        `T_map_model`. Returns the correction and the transform it gives; stores it only with
        `apply: true` (and only if it converged).
      requestBody:
        content:
          application/json:
            schema:
              type: object
              additionalProperties: false
              properties:
                method: {type: string, enum: [icp, gicp], default: gicp, description: "gicp (plane to plane) by default: point-to-point ICP stalls within about a quarter of the sample spacing."}
                max_correspondence_m: {type: number, default: 0.25}
                max_iterations: {type: integer, default: 50, minimum: 1, maximum: 1000}
                downsample_m: {type: number, description: "Voxel grid of both clouds first; default the map's resolution; 0 none."}
                apply: {type: boolean, default: false}
      responses:
        "200":
          description: The alignment.
          content:
            application/json:
              schema:
                type: object
                properties:
                  method: {type: string}
                  converged: {type: boolean}
                  fitness_m2: {type: number, description: "Mean squared distance of aligned points to their nearest measured point (within max_correspondence_m)."}
                  inlier_ratio: {type: number}
                  source_points: {type: integer}
                  target_points: {type: integer}
                  correction: {$ref: "#/components/schemas/Transform"}
                  T_map_model_before: {$ref: "#/components/schemas/Transform"}
                  T_map_model: {$ref: "#/components/schemas/Transform"}
                  applied: {type: boolean}
        "400":
          description: "`invalid_json`, `unknown_field`, `invalid_field`, `invalid_parameter`, `alignment_failed` (fewer than 10 points)."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "404":
          description: "`map_not_found`, `initial_guess_not_found`."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "409":
          description: "`no_measurements` (nothing to align to), `alignment_failed` (apply asked, not converged)."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "413":
          description: "`too_large`: more than 1 M points in either cloud after downsampling."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
  /v1/maps/{id}/merge:
    parameters:
      - $ref: "#/components/parameters/MapId"
    put:
      tags: [merging]
      operationId: mergeInitialGuess
      summary: Merge an initial guess with the measurements by a strategy (a new version)
      description: |
        Rebuilds the map from empty with the chosen strategy over the initial guess and the map's
        recorded measurements (every scan and streamed frame, in order) off the map's commit (scans
        and streams keep landing), then commits the difference as a new version whose `source`
        says how it was made (`kind: merge`, the strategy and its parameters, `measurements`,
        `based_on_version`, and `caught_up_measurements` when frames that landed during the build
        were replayed onto it inside the commit; an iterative merge, or one during which a
        re-fusion, import or other merge landed, is rebuilt inside the commit).
        Strategies (`docs/merging.md`): `iterative` (the IG and the SLAM cloud as one cloud each,
        in `sequence` order), `online` (IG once, then every scan), `prior` (the IG sets prior
        log-odds of its surface and, for closed meshes, of the volume it encloses; then every
        scan). Later scans refine the merged map as they arrive. Nothing changes on an error.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              type: object
              additionalProperties: false
              required: [strategy, initial_guess]
              properties:
                strategy: {type: string, enum: [iterative, online, prior]}
                initial_guess: {type: integer, format: int64, description: "Id of one of this map's initial guesses."}
                sequence:
                  type: array
                  minItems: 1
                  maxItems: 32
                  items: {type: string, enum: [ig, sl]}
                  description: iterative only.
                ig_probability: {type: number, default: 0.7, description: "iterative, online: occupancy probability of the IG's end points, in (0.5, 1)."}
                ig_origin:
                  description: "Rays are cast from here to the IG's points (iterative, online: free space as a measurement; prior: the free prior); null: none. Default: the centre of the model's bounds."
                  type: array
                  nullable: true
                  items: {type: number}
                  minItems: 3
                  maxItems: 3
                prior_probability: {type: number, default: 0.7, description: "prior: prior occupancy probability of the IG's surface voxels, in (0.5, clamp_max]."}
                enclosed: {type: string, enum: [none, occupied, free], description: "prior: the volume a closed mesh encloses: a solid model's walls (occupied) or a hollow box's air (free). Default: free when the mesh fills at least half of its bounding box (a box around a room), occupied when it fills less (walls with their thickness), none for clouds, open meshes and volumes over the point limit."}
                discard_unlogged: {type: boolean, default: false, description: "Merge even though versions since the last merge are not in the measurement log (imports, or fused before schema 2); what they hold is dropped."}
                enclosed_probability: {type: number, description: "prior: default prior_probability for occupied, 0.3 for free."}
                free_probability: {type: number, default: 0.4, description: "prior: prior occupancy probability of the free space between ig_origin and the model, in [clamp_min, 0.5)."}
      responses:
        "200":
          description: The merge.
          content:
            application/json:
              schema:
                type: object
                properties:
                  version: {type: integer, format: int64}
                  changed_leaves: {type: integer}
                  created_version: {type: boolean, description: "false when the merge gives the map as it is."}
                  measurements: {type: integer}
                  ig_surface_voxels: {type: integer}
                  ig_enclosed_voxels: {type: integer}
                  ig_free_voxels: {type: integer}
                  estimated_voxel_visits: {type: integer, description: "The cost estimated before the work, checked against --max-merge-voxel-visits (docs/operations.md)."}
                  source: {type: object, additionalProperties: true}
        "422":
          description: "`merge_too_expensive`: the estimated cost is over `--max-merge-voxel-visits` (refused before any work); `map_too_large`: the merged map would have more leaves than `--max-map-leaves`."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "503":
          description: "`shutting_down`: the server got SIGTERM while the merge ran (cancelled, nothing changed) or before it began; `map_unavailable`: the map is quarantined."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "400":
          description: "`invalid_json`, `unknown_field`, `invalid_field` (also an `ig_origin` more than 1 m outside the model's bounds), `invalid_strategy`, `invalid_sequence` (unknown token, empty, too long, or given to another strategy), `invalid_merge` (a probability out of range), `mesh_not_closed`."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "413":
          description: "`too_large`: the rays from `ig_origin` (or a recorded scan) would cross too many voxels (most such merges are refused before by `422 merge_too_expensive`); `initial_guess_too_large`: the enclosed volume asked for is over the point limit."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "404":
          description: "`map_not_found`, `initial_guess_not_found` (unknown, or another map's)."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "409":
          description: "`no_measurements`: an iterative sequence with `sl` on a map without recorded scans; `unlogged_changes`: versions since the last merge are not in the measurement log (see discard_unlogged)."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
  /v1/maps/{id}/compare:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      tags: [merging]
      operationId: compareMaps
      summary: Quality of the map against a reference map
      description: |
        Completeness (share of the reference's occupied voxels the map calls occupied), precision
        (share of the map's occupied voxels the reference calls occupied), openings preserved
        (share of the reference's free voxels with their centre in an opening box that the map
        calls free) and the share of unknown voxels in the interior box. Pruned leaves count as
        all their voxels. Both maps must have the same resolution.
      parameters:
        - {name: reference, in: query, required: true, schema: {type: integer, format: int64}}
        - $ref: "#/components/parameters/Version"
        - {name: reference_version, in: query, schema: {type: integer, format: int64, minimum: 0}}
        - {name: openings, in: query, description: "Boxes x0,y0,z0,x1,y1,z1 separated by ';' (at most 64).", schema: {type: string}}
        - {name: interior, in: query, description: "One box x0,y0,z0,x1,y1,z1.", schema: {type: string}}
      responses:
        "200":
          description: The metrics.
          content:
            application/json:
              schema:
                type: object
                properties:
                  map: {type: integer}
                  version: {type: integer}
                  reference: {type: integer}
                  reference_version: {type: integer}
                  completeness: {type: number}
                  precision: {type: number}
                  openings_preserved: {type: number, nullable: true, description: "null without openings."}
                  unknown_inside: {type: number, nullable: true, description: "null without an interior box."}
                  counts: {type: object, additionalProperties: {type: integer}}
        "400":
          description: "`invalid_parameter`, `resolution_mismatch`."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "404": {$ref: "#/components/responses/MapOrVersionNotFound"}
        "413":
          description: "`too_large`: the occupied voxels of both maps and the boxes' voxels are more than `max_compare_voxels` (50 M) point queries."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
  /v1/maps/{id}/events:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      tags: [viewer]
      operationId: getMapEvents
      summary: Live events of a map (Server-Sent Events)
      description: |
        A `text/event-stream` ([Server-Sent Events](https://html.spec.whatwg.org/multipage/server-sent-events.html))
        that stays open: the web viewer and other watchers learn of new versions without polling
        and then pull `GET /v1/maps/{id}/diff?from=<held>&to=<version>`. See
        [docs/api/events.md](events.md). Each event has an `id:` (an opaque integer that grows,
        also across server restarts), an `event:` type and one line of JSON `data:`:

        | event | data |
        |---|---|
        | `version` | `{"map_id", "version", "changed_leaves", "source"}` once a version is published (`source` as in `GET .../versions`); the state event has `{"map_id", "version", "current": true}` instead |
        | `sessions` | `{"map_id", "live_sessions", "sessions": [...]}` (as `GET .../sessions?trajectory=false`) when a streaming session starts or ends |
        | `pose` | `{"session", "robot", "pose": {"T_map_base": [tx,ty,tz,qx,qy,qz,qw], "stamp_ns"}, "trajectory_from", "trajectory": [[x,y,z]...], "trajectory_points"}` after each commit of a session: the trail points from index `trajectory_from` on (0 after a thinning: the whole trail) |
        | `deleted` | `{"map_id"}`: the map was deleted; the server then ends the stream |

        A new watcher first gets the state: a `version` event with the current version
        (`"current": true`) and a `sessions` event. A watcher that reconnects with
        `Last-Event-ID` (EventSource does) or `?after=ID` instead gets the events after that id
        replayed, if the server still keeps them (the last 256 per map) and they are from this
        server run; otherwise it gets the state. A comment line (`: heartbeat`) is sent after
        15 s without events. The server writes `retry: 1000` first. A watcher that falls 4096
        events or 8 MiB behind is disconnected (it reconnects with `Last-Event-ID`). Watchers
        cost no thread on the server. HEAD, or a GET that does not go through the streaming
        transport, answers the state events as a finite body.
      parameters:
        - name: after
          in: query
          required: false
          description: "Replay the events after this id (`Last-Event-ID` takes precedence, as EventSource reconnects to the same URL)."
          schema:
            type: integer
            format: int64
            minimum: 0
        - name: Last-Event-ID
          in: header
          required: false
          description: Sent by EventSource when it reconnects; same meaning as `after`.
          schema:
            type: integer
            format: int64
            minimum: 0
      responses:
        "200":
          description: The event stream (ends when the map is deleted or the server stops).
          headers:
            Cache-Control:
              schema:
                type: string
              example: no-cache
          content:
            text/event-stream:
              schema:
                type: string
              example: |
                retry: 1000

                id: 1765533000000000
                event: version
                data: {"current":true,"map_id":1,"version":3}

                id: 1765533000000000
                event: sessions
                data: {"live_sessions":0,"map_id":1,"sessions":[]}

                id: 1765533000000001
                event: version
                data: {"changed_leaves":812,"map_id":1,"source":{"kind":"scan","format":"json","points":2,"origin":[0,0,0],"remote":"127.0.0.1"},"version":4}

        "400":
          description: "`invalid_parameter`: `after` or `Last-Event-ID` is not a non-negative integer."
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              example:
                error:
                  code: invalid_parameter
                  message: after must be a non-negative integer
        "404":
          $ref: "#/components/responses/MapNotFound"
        "405":
          description: "`method_not_allowed` for anything but GET and HEAD."
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"

  /v1/maps/{id}/sessions:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      tags: [viewer, streaming]
      operationId: getMapSessions
      summary: Streaming sessions of a map, with poses and trajectories
      description: |
        The map's streaming sessions (docs/protocol.md), stored ones included: every session that
        ever streamed into the map, live or ended (they outlive a restart; docs/refusion.md), by
        start time, paged with `limit` and `after`. Each has its stored fields (`started_ms`,
        `ended_ms`, `nodes`: trajectory nodes stored); a live one (`live: true`) also its
        counters, the current base pose `T_map_base` and a downsampled trajectory (the full stored
        trajectory: `GET .../sessions/{sid}/trajectory`). A trajectory point is kept when the base
        moved 5 cm or turned 0.1 rad since the last kept one; when 2048 are kept, every second
        one is dropped and both steps double (`trajectory_step_m`), so memory per session is
        bounded and the trail stays even over a long run.
      parameters:
        - name: trajectory
          in: query
          required: false
          description: Include the trajectory points (`false` leaves out the `trajectory` arrays).
          schema:
            type: string
            enum: ["true", "false"]
            default: "true"
        - name: limit
          in: query
          required: false
          schema: {type: integer, minimum: 1, maximum: 1000, default: 100}
        - name: after
          in: query
          required: false
          description: A session id from `next_after`; the page starts after it.
          schema: {type: string}
      responses:
        "200":
          description: The sessions.
          content:
            application/json:
              schema:
                type: object
                required: [map_id, live_sessions, sessions, next_after]
                properties:
                  map_id:
                    type: integer
                    format: int64
                  live_sessions:
                    type: integer
                    description: Sessions not finished.
                  next_after:
                    type: string
                    nullable: true
                    description: Pass as `after` for the next page; null on the last one.
                  sessions:
                    type: array
                    items:
                      type: object
                      required: [id, robot, pose_source, started_ms, ended_ms, nodes, live, connected, finished]
                      description: Stored fields always; the counters, pose and trail only while `live`.
                      properties:
                        live: {type: boolean, description: The server holds the session now.}
                        started_ms: {type: integer, format: int64}
                        ended_ms: {type: integer, format: int64, nullable: true}
                        nodes: {type: integer, description: Trajectory nodes stored (one per fused frame).}
                        id: {type: string}
                        robot: {type: string}
                        map_id: {type: integer, format: int64}
                        pose_source: {type: string, enum: [client, odometry, unknown]}
                        connected: {type: boolean, description: A WebSocket is attached now.}
                        finished: {type: boolean}
                        frames_received: {type: integer}
                        frames_fused: {type: integer}
                        version: {type: integer, format: int64, description: Newest version the session committed or saw.}
                        pose:
                          description: The base pose at the last sensor frame, or null before the first.
                          nullable: true
                          type: object
                          properties:
                            T_map_base:
                              type: array
                              minItems: 7
                              maxItems: 7
                              items: {type: number}
                              description: "[tx, ty, tz, qx, qy, qz, qw], metres"
                            stamp_ns: {type: integer, format: int64}
                        poses_seen: {type: integer}
                        trajectory_points: {type: integer}
                        trajectory_step_m: {type: number}
                        trajectory:
                          type: array
                          items:
                            type: array
                            minItems: 3
                            maxItems: 3
                            items: {type: number}
              example:
                map_id: 1
                live_sessions: 1
                sessions:
                  - id: s-1
                    robot: scout
                    map_id: 1
                    pose_source: client
                    connected: true
                    finished: false
                    frames_received: 12
                    frames_fused: 12
                    version: 3
                    pose: {T_map_base: [2.75, 0.1, 0.5, 0, 0, 0, 1], stamp_ns: 12000}
                    poses_seen: 12
                    trajectory_points: 3
                    trajectory_step_m: 0.05
                    trajectory: [[0, 0.1, 0.5], [0.25, 0.1, 0.5], [0.5, 0.1, 0.5]]
        "400":
          $ref: "#/components/responses/InvalidParameter"
        "404":
          $ref: "#/components/responses/MapNotFound"

  /:
    get:
      tags: [viewer]
      operationId: viewerIndex
      summary: Static web viewer (index.html)
      description: |
        Only when the server has a web root (`--web-root DIR`): serves `DIR/index.html` with
        `Cache-Control: no-cache`. Without a web root: `404 route_not_found`.
      responses:
        "200":
          description: The viewer's index page.
          headers:
            Cache-Control:
              schema:
                type: string
              example: no-cache
          content:
            text/html:
              schema:
                type: string
        "404":
          $ref: "#/components/responses/RouteNotFound"

  /{file}:
    get:
      tags: [viewer]
      operationId: viewerFile
      summary: Static web viewer files
      description: |
        Only when the server has a web root: any GET/HEAD path that is not under `/v1/` and
        matches no route is served from the web root (nested paths like `/js/app.js` too; a
        path containing `..` or naming a directory or a missing file answers
        `404 route_not_found`). Content-Type by extension: `.html` `text/html; charset=utf-8`,
        `.js`/`.mjs` `text/javascript; charset=utf-8`, `.css` `text/css; charset=utf-8`,
        `.json` `application/json`, `.png` `image/png`, `.svg` `image/svg+xml`, `.wasm`
        `application/wasm`, anything else `application/octet-stream`. Always
        `Cache-Control: no-cache`.
      parameters:
        - name: file
          in: path
          required: true
          description: Path of the file relative to the web root.
          schema:
            type: string
          example: app.js
      responses:
        "200":
          description: The file.
          headers:
            Cache-Control:
              schema:
                type: string
              example: no-cache
          content:
            text/html:
              schema:
                type: string
            text/javascript:
              schema:
                type: string
            text/css:
              schema:
                type: string
            application/wasm:
              schema:
                type: string
                format: binary
            application/octet-stream:
              schema:
                type: string
                format: binary
        "404":
          $ref: "#/components/responses/RouteNotFound"

  /v1/maps/{id}/sessions/{sid}/grid:
    parameters:
      - $ref: "#/components/parameters/MapId"
      - name: sid
        in: path
        required: true
        description: A session id (`s-` and 12 hex digits).
        schema: {type: string, maxLength: 64}
    get:
      tags: [streaming]
      operationId: getSessionGrid
      summary: The RBPF's best-particle 2D grid of a session (pose_source rbpf)
      description: |
        The occupancy grid of the best particle of a `pose_source: {"kind": "rbpf"}` session
        (docs/rbpf.md), as last taken by the session: at most every 0.5 s while the filter updates,
        and when the session ends. While the server holds the session (live, or within the resume
        grace) the live grid; after that, and after a restart, the grid the session stored (every
        30 s while it ran, and at its end; `live: false`, header `X-Mapfuse-Grid: stored`). Formats
        as `GET /v1/maps/{id}/grid`: `json` (cells 0..100 = occupancy percent, -1 unknown; `scans`:
        scans processed when taken; `live`), `pgm` and `png` (map_server trinary: 0 occupied at >=
        50 %, 254 free, 205 unknown), `yaml` (map_server metadata naming `map-{id}-{sid}-grid.pgm`).
        404 `session_not_found` for a session this map never had; 409 `no_grid` when its pose
        source is not rbpf or no scan was processed yet; 413 `grid_too_large` for JSON over
        `--max-json-grid-cells`.
      parameters:
        - name: format
          in: query
          required: false
          schema: {type: string, enum: [json, pgm, png, yaml], default: json}
      responses:
        "200":
          description: The grid; header `X-Mapfuse-Scans` gives the scans processed when it was taken.
          content:
            application/json:
              schema:
                type: object
                required: [session, scans, width, height, resolution_m, origin, data]
                properties:
                  session: {type: string}
                  scans: {type: integer}
                  width: {type: integer}
                  height: {type: integer}
                  resolution_m: {type: number}
                  origin: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
                  data: {type: array, items: {type: integer, minimum: -1, maximum: 100}}
            image/x-portable-graymap: {}
            image/png: {}
            application/yaml: {}
        "404":
          description: "`session_not_found` (or `map_not_found`)"
          content: {application/json: {schema: {$ref: "#/components/schemas/Error"}}}
        "409":
          description: "`no_grid`: the session's pose source is not rbpf, or it processed no scan yet"
          content: {application/json: {schema: {$ref: "#/components/schemas/Error"}}}
        "413": {$ref: "#/components/responses/PayloadTooLarge"}
  /v1/maps/{id}/sessions/{sid}/trajectory:
    parameters:
      - $ref: "#/components/parameters/MapId"
      - name: sid
        in: path
        required: true
        description: A session id (`s-` and 12 hex digits).
        schema: {type: string, maxLength: 64}
    get:
      tags: [streaming]
      operationId: getSessionTrajectory
      summary: A session's stored trajectory (JSON or TUM text)
      description: |
        Every node of the session (docs/refusion.md): one per fused frame, its id the frame's
        `seq`, with its stamp and current `T_map_base` (after any correction). `?format=tum`
        gives TUM text, `timestamp tx ty tz qx qy qz qw` per line (seconds; 17 significant digits,
        so a trajectory read and sent back moves nothing). 404 `session_not_found` for an unknown
        session or one of another map.
      parameters:
        - name: format
          in: query
          required: false
          schema: {type: string, enum: [json, tum], default: json}
      responses:
        "200":
          description: The trajectory.
          content:
            application/json:
              schema:
                type: object
                required: [id, robot, pose_source, started_ms, ended_ms, nodes, map_id, trajectory]
                properties:
                  id: {type: string}
                  robot: {type: string}
                  pose_source: {type: string}
                  started_ms: {type: integer, format: int64}
                  ended_ms: {type: integer, format: int64, nullable: true}
                  nodes: {type: integer}
                  map_id: {type: integer, format: int64}
                  trajectory:
                    type: array
                    items:
                      type: object
                      required: [node, stamp_ns, T_map_base]
                      properties:
                        node: {type: integer, format: int64}
                        stamp_ns: {type: integer, format: int64}
                        T_map_base:
                          type: array
                          minItems: 7
                          maxItems: 7
                          items: {type: number}
            text/plain:
              schema: {type: string}
        "400": {$ref: "#/components/responses/RefusionError"}
        "404": {$ref: "#/components/responses/RefusionError"}
    put:
      tags: [streaming]
      operationId: correctSessionTrajectory
      summary: Correct a session's poses; the map is re-fused (one version, kind refusion)
      description: |
        New `T_map_base` for nodes of the session, by node id or by stamp (docs/refusion.md). The
        map is rebuilt from the version before the earliest moved frame by replaying every
        recorded frame in its original order at the current poses, and committed as one version
        (`source.kind` `refusion`) together with the new poses; the answer comes once it is
        durable. Exact: the map then equals a fresh fusion of the same records at these poses.
        Queries and streams go on meanwhile; corrections that arrive during a re-fusion are
        merged into the next one. Scope `map:write`.
      parameters:
        - name: stamp_tolerance_s
          in: query
          required: false
          description: For TUM text, the largest stamp difference that matches a node (default 0.001).
          schema: {type: number, minimum: 0, maximum: 10}
      requestBody:
        required: true
        content:
          application/json:
            schema:
              type: object
              required: [nodes]
              additionalProperties: false
              properties:
                stamp_tolerance_s: {type: number, minimum: 0, maximum: 10}
                nodes:
                  type: array
                  maxItems: 200000
                  items:
                    type: object
                    additionalProperties: false
                    required: [T_map_base]
                    description: Exactly one of node, stamp_ns, stamp.
                    properties:
                      node: {type: integer, format: int64, minimum: 0}
                      stamp_ns: {type: integer, format: int64}
                      stamp: {type: number, description: seconds}
                      T_map_base:
                        type: array
                        minItems: 7
                        maxItems: 7
                        items: {type: number}
            example:
              nodes:
                - {node: 4, T_map_base: [-0.9, -0.2, 1.0, -0.5, 0.5, -0.5, 0.5]}
          text/plain:
            schema: {type: string, description: "TUM: timestamp tx ty tz qx qy qz qw per line, # comments"}
      responses:
        "200":
          description: The correction is in the map (or moved nothing).
          content:
            application/json:
              schema:
                type: object
                properties:
                  version: {type: integer, format: int64}
                  created_version: {type: boolean}
                  changed_leaves: {type: integer}
                  nodes_given: {type: integer}
                  nodes_moved: {type: integer}
                  max_translation_m: {type: number}
                  max_rotation_deg: {type: number}
                  from_version: {type: integer, format: int64}
                  frames_replayed: {type: integer}
                  frames_moved: {type: integer}
                  corrections_merged: {type: integer}
                  seconds: {type: number}
        "400": {$ref: "#/components/responses/RefusionError"}
        "404": {$ref: "#/components/responses/RefusionError"}
        "409": {$ref: "#/components/responses/RefusionError"}
        "413": {$ref: "#/components/responses/RefusionError"}
        "415": {$ref: "#/components/responses/RefusionError"}
        "422": {$ref: "#/components/responses/RefusionError"}
        "503": {$ref: "#/components/responses/RefusionError"}
  /v1/maps/{id}/sessions/{sid}/freeze:
    parameters:
      - $ref: "#/components/parameters/MapId"
      - name: sid
        in: path
        required: true
        schema: {type: string, maxLength: 64}
    post:
      tags: [streaming]
      operationId: freezeSession
      summary: Freeze an ended session (compact its records; its poses can no longer change)
      description: |
        Rewrites the session's relative records as map-frame records at their current poses
        (docs/refusion.md, *Retention*): the map is unchanged, the records take about a fifth of
        the bytes, and corrections of the session get 409 `session_frozen`. 409 `session_live`
        while the session streams. Scope `map:write`.
      responses:
        "200":
          description: The session as stored now, with what was compacted.
          content:
            application/json:
              schema:
                type: object
                properties:
                  id: {type: string}
                  frozen_ms: {type: integer, format: int64}
                  records_compacted: {type: integer}
                  bytes_before: {type: integer}
                  bytes_after: {type: integer}
        "404": {$ref: "#/components/responses/RefusionError"}
        "409": {$ref: "#/components/responses/RefusionError"}
  /v1/maps/{id}/retention:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      tags: [streaming]
      operationId: getRetention
      summary: The map's retention policy
      responses:
        "200":
          description: The policy.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Retention"}
    put:
      tags: [streaming]
      operationId: setRetention
      summary: Set the map's retention policy (when ended sessions freeze)
      description: |
        `freeze_ended_sessions_after_s`: ended sessions are frozen that long after they ended
        (applied every `--retention-sweep-s`); null: never (the default). Scope `map:write`.
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "#/components/schemas/Retention"}
      responses:
        "200":
          description: The policy as stored.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Retention"}
        "400": {$ref: "#/components/responses/RefusionError"}
components:
  parameters:
    MapId:
      name: id
      in: path
      required: true
      description: Map id, a positive integer. Anything else answers `404 map_not_found`.
      schema:
        type: integer
        format: int64
        minimum: 1
      example: 1
    Version:
      name: version
      in: query
      required: false
      description: |
        Version to read (non-negative integer; default the latest). Above the latest:
        `404 version_not_found`; malformed: `400 invalid_parameter`. For JSON query bodies a
        `version` member in the body takes precedence.
      schema:
        type: integer
        format: int64
        minimum: 0
      example: 3

  headers:
    XMapfuseVersion:
      description: The map version the response was computed from (binary and file responses).
      schema:
        type: integer
        format: int64
      example: 1

  examples:
    NewMap:
      summary: A newly created map
      value:
        id: 1
        name: lab
        resolution_m: 0.05
        sensor_model:
          prob_hit: 0.7
          prob_miss: 0.4
          clamp_min: 0.1192
          clamp_max: 0.971
          occupancy_threshold: 0.5
        version: 0
        created: "2026-12-12T07:21:29.349Z"
        updated: "2026-12-12T07:21:29.349Z"
        stats:
          leaves: 0
          nodes: 0
          memory_bytes: 320

  responses:
    RefusionError:
      description: "A refused correction or trajectory read (docs/refusion.md): `session_not_found`, `node_not_found`, `invalid_pose`, `invalid_correction`, `ambiguous_stamp`, `stamp_not_matched`, `too_many_nodes`, `correction_out_of_bounds`, `refusion_conflict`, `refusion_busy`, `session_frozen`, `node_frozen`, `session_live`, `shutting_down`. Nothing changed."
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
    MapNotFound:
      description: "`map_not_found`."
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example:
            error:
              code: map_not_found
              message: map 7 not found
    MapOrVersionNotFound:
      description: "`map_not_found`, `version_not_found`."
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          examples:
            mapNotFound:
              value:
                error:
                  code: map_not_found
                  message: map 7 not found
            versionNotFound:
              value:
                error:
                  code: version_not_found
                  message: version 99 of map 1 not found (latest is 4)
    RouteNotFound:
      description: "`route_not_found` (no web root, or no such file)."
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example:
            error:
              code: route_not_found
              message: no such file
    InvalidParameter:
      description: "`invalid_parameter`: a malformed or out-of-range query parameter."
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          examples:
            version:
              value:
                error:
                  code: invalid_parameter
                  message: version must be a non-negative integer
            bbox:
              value:
                error:
                  code: invalid_parameter
                  message: bbox min must be <= max
            state:
              value:
                error:
                  code: invalid_parameter
                  message: state must be occupied, free or all
            format:
              value:
                error:
                  code: invalid_parameter
                  message: format must be json, pgm, png or yaml
    UnsupportedMediaType:
      description: "`unsupported_media_type`."
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example:
            error:
              code: unsupported_media_type
              message: expected Content-Type application/json, got application/x-www-form-urlencoded
    PayloadTooLarge:
      description: "`payload_too_large` (body over `max_body_bytes`)."
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example:
            error:
              code: payload_too_large
              message: request body exceeds the limit of 268435456 bytes
    VersionConflict:
      description: "`version_conflict`: the store's head moved under the commit; nothing was changed."
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example:
            error:
              code: version_conflict
              message: map 1 is at version 5; cannot commit version 5
    ServerError:
      description: "`storage_error` (the store failed; nothing was changed) or `internal`."
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          examples:
            storage:
              value:
                error:
                  code: storage_error
                  message: the store failed; nothing was changed
            internal:
              value:
                error:
                  code: internal
                  message: internal error

  schemas:
    Retention:
      type: object
      additionalProperties: false
      properties:
        map_id: {type: integer, format: int64, readOnly: true}
        freeze_ended_sessions_after_s: {type: integer, nullable: true, minimum: 0, maximum: 315360000}
        keep_last_frames: {type: integer, nullable: true, minimum: 0, maximum: 1000000000, description: "Relative records kept per session; older nodes are compacted and can no longer move (409 node_frozen)."}
    Error:
      type: object
      description: Body of every error response.
      required: [error]
      additionalProperties: false
      properties:
        error:
          type: object
          required: [code, message]
          additionalProperties: false
          properties:
            code:
              type: string
              description: |
                Stable machine-readable reason, part of the API contract; the full list with
                HTTP statuses is the table in the API description: bad_request, invalid_json,
                unknown_field, invalid_field, invalid_name, invalid_resolution,
                invalid_sensor_model, invalid_points, invalid_origin, out_of_bounds,
                invalid_binary, invalid_parameter, invalid_cloud, invalid_octomap,
                resolution_mismatch, invalid_diff, map_not_found, version_not_found,
                route_not_found, method_not_allowed, version_conflict, payload_too_large,
                too_many_points, too_many_rays, too_many_segments, segment_too_long,
                grid_too_large, too_large, unsupported_media_type, headers_too_large,
                storage_error, internal. Clients should treat unknown codes by HTTP status.
              example: map_not_found
            message:
              type: string
              description: Human-readable explanation; not stable.
      example:
        error:
          code: map_not_found
          message: map 7 not found

    Vec3:
      type: array
      description: "[x, y, z] in metres, finite numbers."
      minItems: 3
      maxItems: 3
      items:
        type: number
      example: [1.0, 0.0, 0.3]

    Health:
      type: object
      required: [status]
      properties:
        status:
          type: string
          enum: [ok]

    Readiness:
      type: object
      required: [ready, maps, load_s]
      properties:
        ready:
          type: boolean
          description: No stored map is left to restore.
        maps:
          type: object
          required: [total, ready, loading, unavailable]
          description: Maps by state (as `state` in the map list); total = ready + loading + unavailable.
          properties:
            total: {type: integer, minimum: 0}
            ready: {type: integer, minimum: 0}
            loading: {type: integer, minimum: 0}
            unavailable: {type: integer, minimum: 0}
        loading_map:
          type: integer
          format: int64
          description: Only while not ready; the map being restored now, or the next one.
        load_s:
          type: number
          description: Seconds the restore has taken so far (until it ended).
        error:
          $ref: "#/components/schemas/Error/properties/error"

    Info:
      type: object
      required: [server, server_version, api_version, diff_format, limits, resolution_m]
      properties:
        server:
          type: string
          example: mapfused
        server_version:
          type: string
          example: 0.1.0
        api_version:
          type: string
          example: v1
        diff_format:
          type: string
          description: Format of `GET /v1/maps/{id}/diff` bodies.
          example: MFD1
        limits:
          type: object
          required: [max_body_bytes, max_points_per_request, max_rays_per_request, max_voxels_per_response, max_grid_cells]
          properties:
            max_body_bytes:
              type: integer
              format: int64
            max_points_per_request:
              type: integer
              format: int64
            max_rays_per_request:
              type: integer
              format: int64
              description: Also the limit on segments per segment query.
            max_voxels_per_response:
              type: integer
              format: int64
            max_grid_cells:
              type: integer
              format: int64
            max_json_grid_cells:
              type: integer
              format: int64
            max_ray_voxels_per_request:
              type: integer
              format: int64
            max_scan_ray_voxels:
              type: integer
              format: int64
            max_scan_updated_voxels:
              type: integer
              format: int64
            max_import_nodes:
              type: integer
              format: int64
        resolution_m:
          type: object
          description: Accepted range of map resolutions.
          required: [min, max]
          properties:
            min:
              type: number
              example: 0.001
            max:
              type: number
              example: 10.0

    SensorModel:
      type: object
      description: |
        OctoMap sensor model (probabilities). Ranges are checked together
        (`invalid_sensor_model`): 0.5 < prob_hit < 1, 0 < prob_miss < 0.5,
        0 < occupancy_threshold < 1, 0 < clamp_min < occupancy_threshold,
        occupancy_threshold < clamp_max < 1. A voxel is occupied when its probability is at
        least `occupancy_threshold`.
      additionalProperties: false
      properties:
        prob_hit:
          type: number
          description: P(occupied | end point in voxel).
          minimum: 0.5
          exclusiveMinimum: true
          maximum: 1
          exclusiveMaximum: true
          default: 0.7
        prob_miss:
          type: number
          description: P(occupied | ray passes through voxel).
          minimum: 0
          exclusiveMinimum: true
          maximum: 0.5
          exclusiveMaximum: true
          default: 0.4
        clamp_min:
          type: number
          description: Lower clamping bound, in (0, occupancy_threshold).
          minimum: 0
          exclusiveMinimum: true
          maximum: 1
          exclusiveMaximum: true
          default: 0.1192
        clamp_max:
          type: number
          description: Upper clamping bound, in (occupancy_threshold, 1).
          minimum: 0
          exclusiveMinimum: true
          maximum: 1
          exclusiveMaximum: true
          default: 0.971
        occupancy_threshold:
          type: number
          minimum: 0
          exclusiveMinimum: true
          maximum: 1
          exclusiveMaximum: true
          default: 0.5

    MapStats:
      type: object
      description: Octree statistics at the latest version.
      required: [leaves, nodes, memory_bytes]
      properties:
        leaves:
          type: integer
          format: int64
        nodes:
          type: integer
          format: int64
        memory_bytes:
          type: integer
          format: int64
          description: Approximate memory used by the octree.

    Map:
      type: object
      required: [id, name, resolution_m, sensor_model, version, created, updated]
      properties:
        id:
          type: integer
          format: int64
          minimum: 1
        name:
          type: string
        resolution_m:
          type: number
          description: Edge length of a voxel in metres.
        sensor_model:
          $ref: "#/components/schemas/SensorModel"
        version:
          type: integer
          format: int64
          minimum: 0
          description: Latest committed version (0 = empty map as created).
        created:
          type: string
          format: date-time
          description: UTC, millisecond precision, e.g. `2026-12-12T07:21:29.349Z`.
        updated:
          type: string
          format: date-time
          description: Last rename or new version, UTC, millisecond precision.
        live_sessions:
          type: integer
          minimum: 0
          description: Streaming sessions currently open on this map (docs/protocol.md).
        stats:
          $ref: "#/components/schemas/MapStats"
        state:
          type: string
          enum: [ready, loading, unavailable]
          description: |
            `loading`: the server started moments ago and has not restored this map yet (`version`
            is the stored one; `stats` and `live_sessions` are absent); every route on it but GET
            and DELETE of the map answers `503 map_loading` with `Retry-After` until it is `ready`.
            `unavailable`: the map failed to load at start and is quarantined (`error` says why;
            `stats` and `live_sessions` are absent); every route on it but GET and DELETE of the map
            answers `503 map_unavailable`. Delete it, or restore the database from a backup.
        error:
          type: object
          description: Only with `state` `unavailable`; `code` is a stable reason (e.g. `storage_error`).
          properties:
            code:
              type: string
            message:
              type: string
      example:
        id: 1
        name: lab
        resolution_m: 0.05
        sensor_model:
          prob_hit: 0.7
          prob_miss: 0.4
          clamp_min: 0.1192
          clamp_max: 0.971
          occupancy_threshold: 0.5
        version: 0
        created: "2026-12-12T07:21:29.349Z"
        updated: "2026-12-12T07:21:29.349Z"
        stats:
          leaves: 0
          nodes: 0
          memory_bytes: 320

    MapList:
      type: object
      required: [maps]
      properties:
        maps:
          type: array
          items:
            $ref: "#/components/schemas/Map"

    MapName:
      type: string
      description: 1 to 200 bytes (UTF-8), no control characters (bytes < 0x20 or 0x7f).
      minLength: 1
      maxLength: 200
      example: lab

    MapCreate:
      type: object
      required: [name, resolution_m]
      additionalProperties: false
      properties:
        name:
          $ref: "#/components/schemas/MapName"
        resolution_m:
          type: number
          description: Voxel edge length in metres, in [0.001, 10].
          minimum: 0.001
          maximum: 10
          example: 0.05
        sensor_model:
          $ref: "#/components/schemas/SensorModel"

    MapUpdate:
      type: object
      required: [name]
      additionalProperties: false
      properties:
        name:
          $ref: "#/components/schemas/MapName"

    ScanRequest:
      type: object
      required: [origin, points]
      additionalProperties: false
      properties:
        origin:
          $ref: "#/components/schemas/Vec3"
        points:
          type: array
          description: End points in the map frame (at most `max_points_per_request`). May be empty.
          items:
            $ref: "#/components/schemas/Vec3"
        max_range_m:
          type: number
          description: Maximum sensor range in metres (> 0). Default no limit.
          minimum: 0
          exclusiveMinimum: true
        source:
          type: object
          description: |
            Free-form metadata merged into the version's `source` record (e.g.
            `{"robot":"r1"}`); `remote`, `points` and `origin` are always set by the server.
          additionalProperties: true

    ScanResult:
      type: object
      required: [version, changed_leaves, points, skipped_points]
      properties:
        version:
          type: integer
          format: int64
          description: The new version, or the current one when `changed_leaves` is 0.
        changed_leaves:
          type: integer
          format: int64
          description: Octree leaves changed by the scan (0 = no version created).
        points:
          type: integer
          format: int64
          description: Points integrated.
        skipped_points:
          type: integer
          format: int64
          description: NaN points skipped (PCD / PLY only; 0 otherwise).

    PointQueryRequest:
      type: object
      required: [points]
      additionalProperties: false
      properties:
        points:
          type: array
          description: At most `max_points_per_request` points.
          items:
            $ref: "#/components/schemas/Vec3"
        version:
          type: integer
          format: int64
          minimum: 0
          description: Version to read (wins over the `version` query parameter).

    VoxelState:
      type: string
      enum: [unknown, free, occupied]

    PointQueryResult:
      type: object
      required: [version, results]
      properties:
        version:
          type: integer
          format: int64
          description: The version answered.
        results:
          type: array
          items:
            type: object
            required: [state, probability]
            properties:
              state:
                $ref: "#/components/schemas/VoxelState"
              probability:
                type: number
                format: float
                description: Occupancy probability of the voxel (0.5 when unknown).

    RayQuery:
      type: object
      required: [origin, direction]
      additionalProperties: false
      properties:
        origin:
          $ref: "#/components/schemas/Vec3"
        direction:
          allOf:
            - $ref: "#/components/schemas/Vec3"
          description: Direction, need not be normalised, must not be zero.
        max_range_m:
          type: number
          minimum: 0
          exclusiveMinimum: true
          maximum: 100000
          default: 100

    RayQueryRequest:
      type: object
      required: [rays]
      additionalProperties: false
      properties:
        rays:
          type: array
          description: At most `max_rays_per_request` rays.
          items:
            $ref: "#/components/schemas/RayQuery"
        ignore_unknown:
          type: boolean
          default: true
          description: true traverses unknown voxels as free; false stops at the first unknown voxel.
        version:
          type: integer
          format: int64
          minimum: 0

    RayQueryResult:
      type: object
      required: [version, results]
      properties:
        version:
          type: integer
          format: int64
        results:
          type: array
          items:
            type: object
            required: [hit, point, distance_m, stopped]
            properties:
              hit:
                type: boolean
              point:
                $ref: "#/components/schemas/Vec3"
              distance_m:
                type: number
              stopped:
                type: string
                enum: [occupied, unknown, max_range]

    Segment:
      type: object
      required: [from, to]
      additionalProperties: false
      properties:
        from:
          $ref: "#/components/schemas/Vec3"
        to:
          $ref: "#/components/schemas/Vec3"

    SegmentQueryRequest:
      type: object
      required: [segments]
      additionalProperties: false
      properties:
        segments:
          type: array
          description: At most `max_rays_per_request` segments.
          items:
            $ref: "#/components/schemas/Segment"
        version:
          type: integer
          format: int64
          minimum: 0

    SegmentQueryResult:
      type: object
      required: [version, results]
      properties:
        version:
          type: integer
          format: int64
        results:
          type: array
          items:
            type: object
            required: [occupied, free, unknown, occupied_runs, occupied_length_m, length_m]
            properties:
              occupied:
                type: integer
                description: Occupied voxels crossed.
              free:
                type: integer
                description: Free voxels crossed.
              unknown:
                type: integer
                description: Unknown voxels crossed.
              occupied_runs:
                type: integer
                description: Maximal runs of consecutive occupied voxels (walls crossed).
              occupied_length_m:
                type: number
                description: Length of the segment inside occupied voxels.
              length_m:
                type: number
                description: Length of the segment.

    Voxel:
      type: object
      required: [center, size_m, probability, state]
      properties:
        center:
          $ref: "#/components/schemas/Vec3"
        size_m:
          type: number
          description: Edge length of the leaf (the resolution, or a power-of-two multiple for pruned leaves).
        probability:
          type: number
        state:
          type: string
          enum: [occupied, free]

    VoxelList:
      type: object
      required: [version, resolution_m, count, truncated, voxels]
      properties:
        version:
          type: integer
          format: int64
        resolution_m:
          type: number
        count:
          type: integer
          format: int64
          description: Number of entries in `voxels`.
        truncated:
          type: boolean
          description: true when more matching leaves existed than `limit`.
        voxels:
          type: array
          items:
            $ref: "#/components/schemas/Voxel"

    GridJson:
      type: object
      required: [version, width, height, resolution_m, origin, data]
      properties:
        version:
          type: integer
          format: int64
        width:
          type: integer
          description: Columns (x).
        height:
          type: integer
          description: Rows (y).
        resolution_m:
          type: number
        origin:
          type: array
          description: World [x, y] of the lower-left corner of cell (0, 0).
          minItems: 2
          maxItems: 2
          items:
            type: number
        data:
          type: array
          description: width × height cells, row-major, row 0 = lowest y; -1 unknown, 0 free, 100 occupied.
          items:
            type: integer
            enum: [-1, 0, 100]

    ImportResult:
      type: object
      required: [version, changed_leaves]
      properties:
        version:
          type: integer
          format: int64
          description: The new version, or the current one when `changed_leaves` is 0.
        changed_leaves:
          type: integer
          format: int64

    VersionInfo:
      type: object
      required: [version, time, time_ms, changed_leaves, source, snapshot, diff_bytes]
      properties:
        version:
          type: integer
          format: int64
        time:
          type: string
          format: date-time
          description: Commit time, UTC, millisecond precision.
        time_ms:
          type: integer
          format: int64
          description: Commit time in milliseconds since the Unix epoch.
        changed_leaves:
          type: integer
          format: int64
        source:
          description: The JSON record of the request that made the version (a string if the stored text is not JSON).
          oneOf:
            - type: object
              additionalProperties: true
              properties:
                kind:
                  type: string
                  description: create, scan or import.
            - type: string
        snapshot:
          type: boolean
          description: A full snapshot of the map is stored at this version.
        diff_bytes:
          type: integer
          format: int64
          description: Size of the version's compressed change set in the store.

    VersionList:
      type: object
      required: [map_id, versions]
      properties:
        map_id:
          type: integer
          format: int64
        versions:
          type: array
          items:
            $ref: "#/components/schemas/VersionInfo"

    Transform:
      type: array
      description: A 4 x 4 rigid transform, row-major (16 numbers).
      minItems: 16
      maxItems: 16
      items: {type: number}

    InitialGuess:
      type: object
      properties:
        id: {type: integer, format: int64}
        map_id: {type: integer, format: int64}
        name: {type: string}
        kind: {type: string, enum: [mesh, cloud]}
        format: {type: string}
        scale_to_m: {type: number}
        T_map_model: {$ref: "#/components/schemas/Transform"}
        created: {type: string, format: date-time}
        stored_bytes: {type: integer, description: "zstd size of the stored file."}
        file_bytes: {type: integer}
        points: {type: integer, description: "Surface samples (meshes) or points (clouds) in the map frame."}
        triangles: {type: integer}
        polygons: {type: integer}
        degenerate_triangles: {type: integer, description: "Zero-area triangles dropped."}
        area_m2: {type: number}
        sample_spacing_m: {type: number}
        closed: {type: boolean, description: "Lines along x, y and z through every voxel centre cross the mesh an even number of times, and the three parities agree on what is inside (two parallel faces are not closed)."}
        enclosed_voxels: {type: integer, nullable: true, description: "null when over the point limit (enclosed_too_large)."}
        enclosed_too_large: {type: boolean}
        enclosed_fill: {type: number, description: "Enclosed voxels / voxels of the bounding box: about 1 for a box around a room, small for walls with their thickness."}
        open_columns: {type: integer}
        skipped_points: {type: integer}
        bounds_m:
          type: object
          properties:
            min: {type: array, items: {type: number}}
            max: {type: array, items: {type: number}}
        alignment: {type: object, additionalProperties: true, description: "The last applied alignment."}
