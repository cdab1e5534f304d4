-- wrk script: single-point JSON queries at random positions inside a box: QUERY_BOUNDS
-- ("x0,y0,z0,x1,y1,z1", metres) or by default geb079's bounds.
-- wrk -t2 -c32 -d20s --latency -s bench/wrk_point_query.lua http://127.0.0.1:PORT
math.randomseed(42)
local b = {-10, -10, 0, 10, 10, 2}
local env = os.getenv("QUERY_BOUNDS")
if env then
  local i = 1
  for v in string.gmatch(env, "[^,]+") do b[i] = tonumber(v); i = i + 1 end
end
request = function()
  local x = b[1] + math.random() * (b[4] - b[1])
  local y = b[2] + math.random() * (b[5] - b[2])
  local z = b[3] + math.random() * (b[6] - b[3])
  local body = string.format('{"points":[[%.3f,%.3f,%.3f]]}', x, y, z)
  return wrk.format("POST", "/v1/maps/1/query/points", {["Content-Type"] = "application/json"}, body)
end
