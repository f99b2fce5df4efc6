"""The Lua scripts of the Redis session store, one per state change (each runs atomically).

Key layout and guarantees: :mod:`spectator.service.redis_store`. Every script takes the session
hash (``<prefix>s:<id>``), the sorted set of live sessions (``<prefix>active``) and, where
it matters, the recorded-observations key (``<prefix>o:<id>``) as KEYS, so a script only
touches keys it declares.

Recorded observations are a list, one element per request (``RPUSH``), and the session hash
keeps their length in bytes (field ``n``). A string grown by ``APPEND`` (the form before the
list) costs Redis up to 2.5 times its length: ``APPEND`` doubles the allocation whenever it
grows. A session recorded as a string before an upgrade goes on as one until it ends.

The scripts that change what a session holds also take the byte budget's keys:
``<prefix>bytes`` (the total), ``<prefix>charges`` (hash id → the session's count) and
``<prefix>charged`` (sorted set id → expiry, ms, of each session holding a charge). A
session's count is ``overhead + #rec + n`` (:func:`~spectator.service.session_record.footprint`);
the total is the sum of the charges, kept so by every script. Redis expires a session's keys
without telling anyone, so a charge whose expiry has passed is reclaimed (taken off the total)
by the first write the budget would refuse, and by every sweep (:data:`RECLAIM`).
"""

from __future__ import annotations

__all__ = ["ADVANCE", "ADVANCE_MANY", "CREATE", "DELETE", "GET_MANY", "RECLAIM", "RECORDED"]

_FUNCTIONS = """
-- Takes back the charges of up to n sessions whose expiry (ms) is at or before now; how many.
local function reclaim(bytes_key, charges_key, charged_key, now, n)
  local ids = redis.call('ZRANGEBYSCORE', charged_key, '-inf', now, 'LIMIT', 0, n)
  if #ids == 0 then return 0 end
  local freed = 0
  for _, id in ipairs(ids) do
    freed = freed + tonumber(redis.call('HGET', charges_key, id) or '0')
  end
  redis.call('HDEL', charges_key, unpack(ids))
  redis.call('ZREM', charged_key, unpack(ids))
  redis.call('DECRBY', bytes_key, freed)
  return #ids
end

-- Whether session id's charge can become `charge` bytes under `limit`; reclaims expired
-- charges first if it cannot. A reclaim may take this session's own charge (its expiry had
-- passed by the caller's clock), so its old charge is read again after one.
local function fits(bytes_key, charges_key, charged_key, id, charge, limit, now)
  local old = tonumber(redis.call('HGET', charges_key, id) or '0')
  if charge <= old then return true end
  if tonumber(redis.call('GET', bytes_key) or '0') + charge - old <= limit then return true end
  reclaim(bytes_key, charges_key, charged_key, now, 1000)
  old = tonumber(redis.call('HGET', charges_key, id) or '0')
  return tonumber(redis.call('GET', bytes_key) or '0') + charge - old <= limit
end

-- Sets a session's charge to `charge` bytes, expiring at `expires` (ms). A step the size of
-- the one before (the usual one) changes only the expiry.
local function charge_to(bytes_key, charges_key, charged_key, id, charge, expires)
  local old = tonumber(redis.call('HGET', charges_key, id) or '0')
  if charge ~= old then
    redis.call('HSET', charges_key, id, charge)
    redis.call('INCRBY', bytes_key, charge - old)
  end
  redis.call('ZADD', charged_key, expires, id)
end

-- Takes a session's charge back (deleted).
local function release(bytes_key, charges_key, charged_key, id)
  local old = redis.call('HGET', charges_key, id)
  if old then
    redis.call('HDEL', charges_key, id)
    redis.call('ZREM', charged_key, id)
    redis.call('DECRBY', bytes_key, tonumber(old))
  end
end

-- Bytes a session has recorded: field n of its hash (a string recorded before n: its length).
local function recorded_len(session_key, obs_key)
  local n = redis.call('HGET', session_key, 'n')
  if n then return tonumber(n) end
  if redis.call('TYPE', obs_key)['ok'] == 'string' then return redis.call('STRLEN', obs_key) end
  return 0
end

-- Appends one request's observations (`before` bytes were recorded), keeps n.
local function record(session_key, obs_key, chunk, before, ttl)
  local pushed = redis.pcall('RPUSH', obs_key, chunk)
  if type(pushed) == 'table' and pushed['err'] then
    redis.call('APPEND', obs_key, chunk)  -- a string recorded before the list
  end
  redis.call('PEXPIRE', obs_key, ttl)
  redis.call('HSET', session_key, 'n', before + #chunk)
end

-- A session's recorded observations, in order, as one string.
local function read_recorded(obs_key)
  local kind = redis.call('TYPE', obs_key)['ok']
  if kind == 'list' then return table.concat(redis.call('LRANGE', obs_key, 0, -1)) end
  if kind == 'string' then return redis.call('GET', obs_key) end
  return ''
end
"""

# KEYS: session, active, obs, bytes, charges, charged. ARGV: now_ms, forget_before_ms, limit,
# t, rec, ttl_ms, expires_ms, id, byte_limit, overhead. Answers {1, '0'}; {0, oldest expiry}
# at the session limit; {-2, oldest charged expiry} beyond the byte budget; {-1} for an id
# that exists.
CREATE = (
    _FUNCTIONS
    + """
redis.call('ZREMRANGEBYSCORE', KEYS[2], '-inf', '(' .. ARGV[2])
local live = redis.call('ZCOUNT', KEYS[2], '(' .. ARGV[1], '+inf')
if live >= tonumber(ARGV[3]) then
  local first = redis.call('ZRANGEBYSCORE', KEYS[2], '(' .. ARGV[1], '+inf',
                           'WITHSCORES', 'LIMIT', 0, 1)
  return {0, first[2] or ARGV[1]}
end
local charge = tonumber(ARGV[10]) + #ARGV[5]
if not fits(KEYS[4], KEYS[5], KEYS[6], ARGV[8], charge, tonumber(ARGV[9]), ARGV[1]) then
  local first = redis.call('ZRANGE', KEYS[6], 0, 0, 'WITHSCORES')
  return {-2, first[2] or ARGV[1]}
end
if redis.call('EXISTS', KEYS[1]) == 1 then return {-1, '0'} end
redis.call('HSET', KEYS[1], 't', ARGV[4], 'rec', ARGV[5], 'n', 0)
redis.call('PEXPIRE', KEYS[1], ARGV[6])
redis.call('ZADD', KEYS[2], ARGV[7], ARGV[8])
charge_to(KEYS[4], KEYS[5], KEYS[6], ARGV[8], charge, ARGV[7])
return {1, '0'}
"""
)

# KEYS: session, active, obs, bytes, charges, charged. ARGV: expected_t, new_t, rec, ttl_ms,
# expires_ms, id, obs, byte_limit, overhead, now_ms. Answers 1 (written), 0 (t moved on), -1
# (no session), -2 (beyond the byte budget: nothing written).
ADVANCE = (
    _FUNCTIONS
    + """
local t = redis.call('HGET', KEYS[1], 't')
if not t then return -1 end
if t ~= ARGV[1] then return 0 end
local before = recorded_len(KEYS[1], KEYS[3])
local charge = tonumber(ARGV[9]) + #ARGV[3] + before + #ARGV[7]
if not fits(KEYS[4], KEYS[5], KEYS[6], ARGV[6], charge, tonumber(ARGV[8]), ARGV[10]) then
  return -2
end
redis.call('HSET', KEYS[1], 't', ARGV[2], 'rec', ARGV[3])
redis.call('PEXPIRE', KEYS[1], ARGV[4])
redis.call('ZADD', KEYS[2], 'XX', ARGV[5], ARGV[6])
if ARGV[7] ~= '' then record(KEYS[1], KEYS[3], ARGV[7], before, ARGV[4]) end
charge_to(KEYS[4], KEYS[5], KEYS[6], ARGV[6], charge, ARGV[5])
return 1
"""
)

# Many sessions in one call (POST /v1/steps): one command and one reply instead of one per
# session, which redis-py would each pack and parse in Python.
# KEYS: active, then a session key per item. ARGV: an id per item.
GET_MANY = """
local out = {}
for i = 2, #KEYS do
  local rec = redis.call('HGET', KEYS[i], 'rec')
  if rec then
    out[i - 1] = rec
  elseif redis.call('ZSCORE', KEYS[1], ARGV[i - 1]) then
    out[i - 1] = 0
  else
    out[i - 1] = -1
  end
end
return out
"""

# KEYS: active, bytes, charges, charged, then (session, obs) per item. ARGV: ttl_ms,
# byte_limit, overhead, now_ms, then 6 per item: expected_t, new_t, rec, expires_ms, id, obs.
# Answers per item as ADVANCE does.
ADVANCE_MANY = (
    _FUNCTIONS
    + """
local out = {}
local n = (#KEYS - 4) / 2
local limit, overhead = tonumber(ARGV[2]), tonumber(ARGV[3])
for i = 1, n do
  local key, obs_key, a = KEYS[3 + 2 * i], KEYS[4 + 2 * i], 4 + 6 * (i - 1)
  local t = redis.call('HGET', key, 't')
  if not t then
    out[i] = -1
  elseif t ~= ARGV[a + 1] then
    out[i] = 0
  else
    local id = ARGV[a + 5]
    local before = recorded_len(key, obs_key)
    local charge = overhead + #ARGV[a + 3] + before + #ARGV[a + 6]
    if not fits(KEYS[2], KEYS[3], KEYS[4], id, charge, limit, ARGV[4]) then
      out[i] = -2
    else
      redis.call('HSET', key, 't', ARGV[a + 2], 'rec', ARGV[a + 3])
      redis.call('PEXPIRE', key, ARGV[1])
      redis.call('ZADD', KEYS[1], 'XX', ARGV[a + 4], id)
      if ARGV[a + 6] ~= '' then record(key, obs_key, ARGV[a + 6], before, ARGV[1]) end
      charge_to(KEYS[2], KEYS[3], KEYS[4], id, charge, ARGV[a + 4])
      out[i] = 1
    end
  end
end
return out
"""
)

# KEYS: session, active, obs, bytes, charges, charged. ARGV: id. Answers the record and the
# recorded observations; gives the session's charge back (also when it has just expired).
DELETE = (
    _FUNCTIONS
    + """
local rec = redis.call('HGET', KEYS[1], 'rec')
release(KEYS[4], KEYS[5], KEYS[6], ARGV[1])
if not rec then
  if redis.call('ZSCORE', KEYS[2], ARGV[1]) then return {0} end
  return {-1}
end
local obs = read_recorded(KEYS[3])
redis.call('DEL', KEYS[1], KEYS[3])
redis.call('ZREM', KEYS[2], ARGV[1])
return {1, rec, obs}
"""
)

# KEYS: obs. Answers the recorded observations (empty if none).
RECORDED = (
    _FUNCTIONS
    + """
return read_recorded(KEYS[1])
"""
)

# KEYS: bytes, charges, charged. ARGV: now_ms, n. Takes back the charges of up to n sessions
# that have expired; answers how many.
RECLAIM = (
    _FUNCTIONS
    + """
return reclaim(KEYS[1], KEYS[2], KEYS[3], ARGV[1], tonumber(ARGV[2]))
"""
)
