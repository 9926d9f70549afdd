# Seconds from the first "node up" to "all nodes matched" in one launch log (stdin); see
# scripts/discovery_stress.sh.
import sys, datetime
t = {}
for line in sys.stdin:
    if line[:2] != "20":
        continue
    d = datetime.datetime.fromisoformat(line.split()[0].replace("Z", "+00:00")).timestamp()
    if "node up" in line:
        t.setdefault("up", d)
    if "all nodes matched" in line:
        t["matched"] = d
print("%.2f" % (t["matched"] - t["up"]) if "matched" in t else "NO_MATCH")
